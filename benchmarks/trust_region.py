"""The trust radius on a reachable target: does the machine verify what the loop believes?

    python benchmarks/trust_region.py [--out benchmarks/results/trust_region.json]
    python benchmarks/trust_region.py --band-edge 0.004 --variants "1 mm, 6 rounds" [--reuse-factor]
        [--out benchmarks/results/trust_region_banded[_reuse].json]

The reachable problem of tests/test_design.py: the default scene on its coarse CI mesh (20 mm,
no bands), boards 15 mm short of the corners; the target is the machine's own membrane, moved
by a known pose; the design starts from boards lifted or lowered by up to 0.8 mm, pose and
pressure held. Gauss-Newton, 6 steps per round, "rigid" contact motion, no carried factors
(``plain_options`` of ``design_ablation.py``). Variants: no trust radius (2 rounds) and trust
radii of 0.5, 1 and 2 mm over 4 or 8 rounds. Each round ends with a
re-simulation from scratch; the radius is held fixed (``ablation.trust_update = "fixed"``): a
round that verifies worse than the best so far is discarded and the next restarts from the best
with half the discarded round's largest node move as its radius. The design's default ratio test
(``DesignOptions.trust_radius``) chooses between these radii round by round.
Every variant runs all its rounds (``max_restarts = None``): the study shows what restarts
below the noise floor give.

``--band-edge`` meshes 4 mm (say) across the boards. Without bands the machine map is
discontinuous at this scale: a 20 mm vertex that sticks on the 6.5 mm bullnose lands millimetres
elsewhere when its load step changes, so lifting all boards by 0.3 mm moves a stuck vertex by
6.9 mm and the panel by 2.3 mm (0.09 mm for a 0.1 mm lift; ``benchmarks/lift_response.py``). That
sets the noise floor of the verified error in the tests (about 0.05 mm).

Reported per variant: per round the optimised (frozen-contact) and verified (re-simulated) MAE,
the round returned, its verification at the design's pose, how far the boards end from the
true ones (max node distance, mm), and the time.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from flexmold_jax.design.curves import arc_parameter
from flexmold_jax.design.icp import rotation_exp
from flexmold_jax.design import optimize_supports
from flexmold_jax.output import write_json
from design_ablation import plain_options, reachable_problem

ROOT = Path(__file__).resolve().parents[1]
GN = dict(max_steps=6, optimize_pressure=False, icp=False, rel_tol=1e-4,
          ablation=dict(optimizer="gauss-newton", trust_update="fixed"))
VARIANTS = {
    "none, 2 rounds": dict(rounds=2),
    "1 mm, 4 rounds": dict(rounds=4, trust_radius=1e-3),
    "1 mm, 8 rounds": dict(rounds=8, trust_radius=1e-3),
    "2 mm, 4 rounds": dict(rounds=4, trust_radius=2e-3),
    "0.5 mm, 8 rounds": dict(rounds=8, trust_radius=5e-4),
}
EXTRA = {"1 mm, 6 rounds": dict(rounds=6, trust_radius=1e-3)}  # run by name only (the banded study)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="default benchmarks/results/trust_region.json (trust_region_banded.json with --band-edge)")
    ap.add_argument("--band-edge", type=float, default=None, help="mesh edge across the boards, m (default: none)")
    ap.add_argument("--reuse-factor", action="store_true",
                    help="the design's deflations carry their Cholesky factor (contact.reuse_factor; the target is made without)")
    ap.add_argument("--variants", nargs="+", choices=sorted({**VARIANTS, **EXTRA}), default=list(VARIANTS),
                    help="default: all but the extra ones")
    args = ap.parse_args()
    suffix = ("" if args.band_edge is None else "_banded") + ("_reuse" if args.reuse_factor else "")
    out = args.out or ROOT / "benchmarks" / "results" / f"trust_region{suffix}.json"
    pose = (rotation_exp((0.01, 0.0, -0.006)), np.array([0.0, 0.0015, 0.0]))  # as in tests/test_design.py
    scene, start, target = reachable_problem(edge=0.02, pose=pose, band_edge=args.band_edge)
    if args.reuse_factor:
        # a carried factor without exact pins, kept while a chord step quarters the residual (the stored run's)
        start = dataclasses.replace(start, contact=dataclasses.replace(start.contact, reuse_factor=True,
                                                                       chord_contraction=0.25))
    rows = {}
    for name in args.variants:
        kw = {**VARIANTS, **EXTRA}[name]
        t0 = time.perf_counter()
        d = optimize_supports(start, target, plain_options(verify=True, max_restarts=None, **GN, **kw))
        drift = [float(np.linalg.norm(c - arc_parameter(s.array, c)[1], axis=1).max() * 1e3)
                 for c, s in zip(d.curves, scene.supports)]
        rows[name] = dict(options=kw, seconds=time.perf_counter() - t0, chosen_round=d.chosen_round,
                          rounds=[dict(optimized_mae_mm=r["optimized"]["mae_mm"], verified_mae_mm=r["verification"]["mae_mm"])
                                  for r in d.rounds],
                          optimized_mae_mm=d.metrics["optimized"]["mae_mm"], verified_mae_mm=d.metrics["verification"]["mae_mm"],
                          verified_at_design_pose_mae_mm=d.metrics["verification_fixed_pose"]["mae_mm"],
                          board_drift_mm=drift, trust_radius_m=[r.get("trust_radius_m") for r in d.rounds],
                          moved_m=[r.get("moved_m") for r in d.rounds])
        r = rows[name]
        print(f"{name:18s}: optimised {r['optimized_mae_mm']:.4f}, verified {r['verified_mae_mm']:.4f} "
              f"(design pose {r['verified_at_design_pose_mae_mm']:.4f}) mm, round {d.chosen_round} of "
              f"{len(d.rounds)}, boards off by {max(drift):.2f} mm, {r['seconds']:.0f} s")
        print("   per round (optimised / verified):", ", ".join(f"{x['optimized_mae_mm']:.4f} / {x['verified_mae_mm']:.4f}"
                                                          for x in r["rounds"]))
    write_json(out, dict(problem="tests/test_design.py reachable target", band_edge_m=args.band_edge,
                         reuse_factor=args.reuse_factor,
                         vertices=int(scene.mesh.n_vertices), variants=rows))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
