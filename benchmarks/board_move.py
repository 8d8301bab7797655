"""How smoothly the machine answers a small board move: one board moved up or outward by 0 .. 0.5 mm.

    python benchmarks/board_move.py [--across 0.0015 0.001] [--board 0] [--largest 0.0005] [--step 0.000025]
                                    [--directions up outward] [--stagger golden] [--out PATH]

The default scene (four boards around the 205 x 205 mm panel region, -1000 Pa); board ``--board``
(0: the one at x = +130 mm) is lifted (+y) or moved outward (+x) by d = 0, 0.025, ..., 0.5 mm and
the scene deflated again from scratch on the same mesh (the strips stay where the unmoved boards
put them, as a design's mesh does), for each strip row spacing ``--across`` (the first is the
library's default), and at the first spacing for each further ``--stagger`` of the rows. The response is the mean vertical move of the panel region (41 x 41 grid of
fixed x, z points) against d. Its roughness is the rms deviation from a cubic fit over d, relative
to the response's range: a smooth machine, whose response may still be nonlinear (fresh material
sticking), stays far below 5 %. Also recorded: the largest single jump between neighbouring d
relative to the typical step, and the contacts per run.

Runs are cached in ``benchmarks/results/resolution_runs/`` (gitignored). Writes
``benchmarks/results/board_move.json`` and ``board_move.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from flexmold_jax.machine import MembraneConfig, Support, deflate, default_scene, height_at
from flexmold_jax.output import atomic_path, write_json

ROOT = Path(__file__).resolve().parents[1]
GRID = 41
DIRECTIONS = ("up", "outward")


def moved(scene, board: int, outward: float, up: float) -> tuple:
    """The scene's supports with support ``board`` moved ``outward`` m in plan (along the normal of its chord,
    away from the centre) and ``up`` m."""
    sup = list(scene.supports)
    P = sup[board].array
    t = P[-1, [0, 2]] - P[0, [0, 2]]
    n = np.array([t[1], -t[0]]) / np.linalg.norm(t)
    n *= np.sign(n @ P[:, [0, 2]].mean(0))
    sup[board] = Support(tuple(map(tuple, (P + [outward * n[0], up, outward * n[1]]).tolist())), sup[board].radius)
    return tuple(sup)


def heights(res, scene):
    hx, hz = scene.panel_half_size
    gx, gz = np.meshgrid(np.linspace(-hx, hx, GRID), np.linspace(-hz, hz, GRID), indexing="ij")
    return height_at(res.x, scene.mesh.F, np.stack([gx.ravel(), gz.ravel()], 1))


def sweep(across: float, board: int, direction: str, ds, cache: Path, stagger=None):
    """(d (k,), mean vertical move (k,) m, contacts (k,), seconds (k,)) of one mesh and direction; each
    deflation cached on its own, so an interrupted sweep resumes."""
    stagger = MembraneConfig().band_stagger if stagger is None else stagger
    scene = default_scene(membrane=MembraneConfig(band_edge=across, band_stagger=stagger))
    tag = "" if stagger == 4 else f"_s{stagger}"
    base = None
    move, contacts, seconds = [], [], []
    for d in ds:
        path = cache / f"board_move_a{across:g}{tag}_b{board}_{direction}_{d:g}.npz"
        if not path.exists():
            if base is None:
                base = deflate(scene)
                h0 = heights(base, scene)
            t = time.perf_counter()
            sup = moved(scene, board, *((d, 0.0) if direction == "outward" else (0.0, d)))
            res = base if d == 0 else deflate(dataclasses.replace(scene, supports=sup), inflation=base.inflation)
            cache.mkdir(parents=True, exist_ok=True)
            np.savez(path, move=float(np.nanmean(heights(res, scene) - h0)), contacts=int(res.contact.sum()),
                     time=time.perf_counter() - t)
        z = np.load(path)
        move.append(float(z["move"]))
        contacts.append(int(z["contacts"]))
        seconds.append(float(z["time"]))
        print(f"across {across * 1e3:g} mm, {direction} {d * 1e3:.3f} mm: panel moved {move[-1] * 1e3:+.5f} mm, "
              f"{contacts[-1]} contacts, {seconds[-1]:.1f} s", flush=True)
    return np.asarray(ds), np.array(move), np.array(contacts), np.array(seconds)


def roughness(d, y):
    """(rms deviation from a cubic fit over d / the range of y, largest jump / median jump, the fit)."""
    c = np.polyfit(d, y, 3)
    resid = y - np.polyval(c, d)
    rng = np.ptp(y)
    jumps = np.abs(np.diff(y))
    return float(np.sqrt(np.mean(resid ** 2)) / rng), float(jumps.max() / max(np.median(jumps), 1e-300)), c


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--across", type=float, nargs="*", default=[MembraneConfig().band_edge, 0.001])
    ap.add_argument("--board", type=int, default=0)
    ap.add_argument("--largest", type=float, default=0.0005, help="the largest move, m")
    ap.add_argument("--step", type=float, default=0.000025, help="move step, m")
    ap.add_argument("--directions", nargs="*", default=list(DIRECTIONS), choices=DIRECTIONS)
    ap.add_argument("--stagger", nargs="*", default=[], help="further membrane.band_stagger values (1, 'golden', ...), "
                    "each swept at the first --across")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "board_move.json")
    args = ap.parse_args()
    cache = args.out.parent / "resolution_runs"
    ds = np.round(np.arange(0.0, args.largest + 0.5 * args.step, args.step), 12)
    curves = []
    default = MembraneConfig().band_stagger
    staggers = [int(x) if x.isdigit() else x for x in args.stagger]
    for a, stagger in [(a, default) for a in args.across] + [(args.across[0], x) for x in staggers]:
        for direction in args.directions:
            d, y, contacts, seconds = sweep(a, args.board, direction, ds, cache, stagger)
            rough, jump, c = roughness(d, y)
            curves.append(dict(across_m=a, stagger=stagger, direction=direction, board=args.board, d_m=d.tolist(), move_m=y.tolist(),
                               contacts=contacts.tolist(), time_s=seconds.tolist(), range_mm=float(np.ptp(y) * 1e3),
                               gain_at_largest=float(y[-1] / d[-1]), roughness=rough, largest_jump_over_median=jump,
                               cubic=c.tolist()))
            print(f"across {a * 1e3:g} mm, stagger {stagger}, {direction}: range {np.ptp(y) * 1e3:.4f} mm, gain {y[-1] / d[-1]:.3f}, "
                  f"roughness {100 * rough:.2f} % of the range, largest jump {jump:.1f} x the median", flush=True)
    write_json(args.out, dict(scene="default_scene()", curves=curves))
    plot(args.out.with_suffix(".png"), curves)
    print(f"wrote {args.out}")


def plot(path: Path, curves):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    directions = sorted({c["direction"] for c in curves}, key=DIRECTIONS.index)
    fig, axes = plt.subplots(1, len(directions), figsize=(5.5 * len(directions), 4.2), squeeze=False)
    for ax, direction in zip(axes[0], directions):
        for c in (c for c in curves if c["direction"] == direction):
            d, y = np.array(c["d_m"]) * 1e3, np.array(c["move_m"]) * 1e3
            line, = ax.plot(d, y, "o", ms=3, label=f"{c['across_m'] * 1e3:g} mm rows, stagger {c['stagger']}: "
                            f"roughness {100 * c['roughness']:.1f} %")
            dd = np.linspace(d[0], d[-1], 200)
            ax.plot(dd, np.polyval(c["cubic"], dd * 1e-3) * 1e3, "-", lw=0.8, color=line.get_color())
        ax.set_xlabel(f"board {curves[0]['board']} moved {direction} [mm]")
        ax.set_ylabel("mean vertical move of the panel region [mm]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")


if __name__ == "__main__":
    main()
