"""How smoothly the machine responds to its boards: lift all four by d, deflate again, compare.

    python benchmarks/lift_response.py [--out benchmarks/results/lift_response.json]

The reachable problem's scene (tests/test_design.py: 20 mm centre edges, boards 15 mm short of
the corners), without bands across the boards and with 4 mm bands. For lifts d of 0.1, 0.3 and
1 mm it reports the panel region's response (mean |dy| / d over |x|, |z| <= 90 mm; a smooth map
gives about the same ratio at every d), the mean and largest panel change, and the largest move
of a stuck vertex. A move of a stuck vertex far beyond d means it stuck elsewhere on the pipe:
the map jumps there, and no design can verify below the jump.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from flexmold_jax.machine import deflate
from flexmold_jax.output import write_json
from design_ablation import lifted, reachable_scene

ROOT = Path(__file__).resolve().parents[1]
LIFTS = (1e-4, 3e-4, 1e-3)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "lift_response.json")
    args = ap.parse_args()
    rows = {}
    for band in (None, 0.004):
        scene = reachable_scene(edge=0.02, band_edge=band)
        t0 = time.perf_counter()
        base = deflate(scene)
        seconds = time.perf_counter() - t0
        inside = (np.abs(base.x[:, 0]) <= 0.09) & (np.abs(base.x[:, 2]) <= 0.09)
        stuck = base.pinned & (base.contact_curve >= 0)
        lifts = []
        for d in LIFTS:
            r = deflate(lifted(scene, (d,) * len(scene.supports)))
            dx = r.x - base.x
            both = stuck & r.pinned
            lifts.append(dict(lift_mm=d * 1e3, response=float(np.abs(dx[inside, 1]).mean() / d),
                              panel_mean_mm=float(np.linalg.norm(dx[inside], axis=1).mean() * 1e3),
                              panel_max_mm=float(np.linalg.norm(dx[inside], axis=1).max() * 1e3),
                              stuck_max_mm=float(np.linalg.norm(dx[both], axis=1).max() * 1e3),
                              contacts_changed=int(np.sum(r.pinned != base.pinned))))
            x = lifts[-1]
            print(f"bands {band}: lift {x['lift_mm']:.1f} mm: response {x['response']:.3f}, panel mean "
                  f"{x['panel_mean_mm']:.4f} / max {x['panel_max_mm']:.4f} mm, stuck vertex moved up to "
                  f"{x['stuck_max_mm']:.3f} mm, {x['contacts_changed']} contacts changed", flush=True)
        rows["none" if band is None else f"{band * 1e3:g} mm"] = dict(band_edge_m=band, vertices=int(scene.mesh.n_vertices),
                                                                     deflation_s=seconds, lifts=lifts)
    write_json(args.out, dict(problem="tests/test_design.py reachable scene", meshes=rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
