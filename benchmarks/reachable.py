"""Targets the machine itself made, designed again as a user would: how close the loop comes.

    python benchmarks/reachable.py [--targets square twisted skewed skewed-gaps] [--rounds 2]
                                   [--out benchmarks/results/reachable.json]

Each target of the family deflates a scene of the default machine at the default resolution
(boards below; pressure ``p_true``), crops the panel region well inside the boards (vertices at
least ``--margin`` from every board centerline in plan, inside a 200 x 200 mm square), moves it
by a known rigid motion (``POSE``: panel = A x + b), writes it as a PLY mesh and loads it with
:func:`flexmold_jax.load_panel` (the 8 x 8 B-spline fit a user's mesh gets), then designs it with
``design_mold(panel, default_scene(), DesignOptions(rounds=...))``. Per target it records:

* the representation error: the fitted surface against the membrane it came from (the loader's
  ``fit_rms``, ``fit_max``: the cropped mesh's vertices to the surface), and the mean and largest
  distance of the surface's 81 x 81 samples to the whole made membrane's triangles (where the
  surface runs past the crop, against the membrane's own continuation), also over its inner half;
* the start (Weingarten at p*), optimised and verified MAE / MAX, mm;
* where the verified errors sit: mean over the inner half of the panel, and the largest error's
  position (distance to the nearest corner of the panel's footprint);
* p* against ``p_true``, and the design's pose against the truth: the angle between the true and
  the designed machine vertical in the panel frame (tilt, degrees).

The family (``FAMILY``): "square", the default four-piece frame (boards meeting at the corners);
"twisted", the same square with its corners at alternating heights and 15 mm gaps; "skewed", a
skewed quadrilateral (sides 6-12 degrees off the axes) with meeting corners and sagging boards;
"skewed-gaps", the boards of ``experiments/configs/skewed_scene.toml`` (twisted, sagging, 15 mm
gaps). Writes JSON (``--out``), one record per target, and the designs' folders under
``--keep`` if given.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import meshio
import numpy as np
from scipy.spatial.transform import Rotation

import flexmold_jax as fm
from flexmold_jax.design.metrics import distances
from flexmold_jax.design.pressure import Target
from flexmold_jax.machine import Support, default_scene, square_supports
from flexmold_jax.geometry.polyline import closest_on_polyline
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]
POSE = (np.array([0.012, 0.06, -0.009]), np.array([0.01, -0.035, 0.006]))  # rotation vector (rad), shift (m)


def quad_supports(corners, heights, sag=0.004, gap=0.0, samples=25, radius=0.005):
    """Four boards along the sides of a quadrilateral: board i from plan corner i to corner i + 1
    ((4, 2) (x, z), m), its height linear between the corners' ``heights`` (4,) and dipping by
    ``sag`` (m) at its middle, stopped ``gap`` (m) short of both corners."""
    C, H = np.asarray(corners, float), np.asarray(heights, float)
    out = []
    for i in range(4):
        a, b, ya, yb = C[i], C[(i + 1) % 4], H[i], H[(i + 1) % 4]
        L = np.linalg.norm(b - a)
        tau = np.linspace(gap / L, 1 - gap / L, samples)
        P = a + tau[:, None] * (b - a)
        y = ya + tau * (yb - ya) - 4 * sag * tau * (1 - tau)
        out.append(Support(tuple(map(tuple, np.stack([P[:, 0], y, P[:, 1]], 1).tolist())), radius))
    return tuple(out)


def _skewed_scene_supports():
    from flexmold_jax.config import load_scene
    return load_scene(ROOT / "experiments" / "configs" / "skewed_scene.toml").supports


FAMILY = {
    "square": (lambda: square_supports(), -1000.0),
    "twisted": (lambda: quad_supports([(-0.13, -0.13), (0.13, -0.13), (0.13, 0.13), (-0.13, 0.13)],
                                      [0.055, 0.045, 0.055, 0.045], gap=0.015), -900.0),
    "skewed": (lambda: quad_supports([(-0.125, -0.14), (0.145, -0.115), (0.125, 0.15), (-0.14, 0.12)],
                                     [0.05, 0.058, 0.047, 0.055], sag=0.006), -800.0),
    "skewed-gaps": (_skewed_scene_supports, -800.0),
}


def make_target(name: str, folder: Path, margin: float):
    """Deflate the family's scene ``name``, crop, move by ``POSE``, write ``folder/<name>.ply``.

    Returns (path, the cropped membrane's vertices (k, 3) in the panel frame, p_true, A, b, the made
    deflation, its mesh's faces)."""
    supports, p_true = FAMILY[name][0](), FAMILY[name][1]
    scene = default_scene(supports=supports, pressure=p_true)
    res = fm.deflate(scene)
    x = res.x
    gap = np.min([closest_on_polyline(s.array[:, [0, 2]], x[:, [0, 2]]).distance for s in supports], axis=0)
    keep = (gap >= margin) & np.all(np.abs(x[:, [0, 2]]) <= 0.1, axis=1)
    F = scene.mesh.F[np.all(keep[scene.mesh.F], axis=1)]
    used = np.unique(F)
    index = -np.ones(len(x), int)
    index[used] = np.arange(len(used))
    A, b = Rotation.from_rotvec(POSE[0]).as_matrix(), POSE[1]
    P = x[used] @ A.T + b
    path = folder / f"{name}.ply"
    meshio.write(path, meshio.Mesh(P, [("triangle", index[F])]))
    return path, P, p_true, A, b, res, scene.mesh.F


def run_target(name: str, rounds: int, margin: float, keep: Path | None):
    with tempfile.TemporaryDirectory() as tmp:
        path, P, p_true, A, b, made, F_made = make_target(name, Path(tmp), margin)
        panel = fm.load_panel(path)
    # the fitted surface's samples against the whole made membrane (in the panel frame): where the
    # surface runs past the cropped mesh, it is measured against the membrane's own continuation
    S = Target.from_panel(panel, samples=81).points
    rep = distances(made.x @ A.T + b, F_made, S)
    lo, hi = S.min(0), S.max(0)
    rep_inner = np.all(np.abs(S[:, [0, 2]] - (lo + hi)[[0, 2]] / 2) <= (hi - lo)[[0, 2]] / 4, axis=1)
    t = time.perf_counter()
    d = fm.design_mold(panel, default_scene(), fm.DesignOptions(rounds=rounds, progress=False))
    seconds = time.perf_counter() - t
    if keep is not None:
        fm.write_design(d, keep / name)
    R, tv = d.verification_pose
    posed = d.target.points @ np.asarray(R).T + np.asarray(tv)
    err = distances(d.verification.x, d.scene.mesh.F, posed) * 1e3
    Q = d.target.points
    lo, hi = Q.min(0), Q.max(0)
    inner = np.all(np.abs(Q[:, [0, 2]] - (lo + hi)[[0, 2]] / 2) <= (hi - lo)[[0, 2]] / 4, axis=1)
    corners = np.array([[lo[0], lo[2]], [lo[0], hi[2]], [hi[0], lo[2]], [hi[0], hi[2]]])
    worst = int(np.argmax(err))
    up_true, up_design = A @ np.array([0.0, 1.0, 0.0]), np.asarray(R).T @ np.array([0.0, 1.0, 0.0])
    tilt = float(np.degrees(np.arccos(np.clip(up_true @ up_design, -1.0, 1.0))))
    m = d.metrics
    row = dict(target=name, p_true_pa=p_true, n_target_vertices=len(P),
               fit_rms_mm=panel.fit_rms * 1e3, fit_max_mm=panel.fit_max * 1e3,
               representation_mean_mm=float(np.mean(rep) * 1e3), representation_max_mm=float(np.max(rep) * 1e3),
               representation_inner_half_max_mm=float(np.max(rep[rep_inner]) * 1e3),
               start=[m["initial"]["mae_mm"], m["initial"]["max_mm"]],
               optimized=[m["optimized"]["mae_mm"], m["optimized"]["max_mm"]],
               verified=[m["verification"]["mae_mm"], m["verification"]["max_mm"]],
               verified_inner_half_mean_mm=float(err[inner].mean()),
               largest_error_mm=float(err[worst]),
               largest_error_to_corner_mm=float(np.linalg.norm(corners - Q[worst, [0, 2]], axis=1).min() * 1e3),
               p_star_pa=float(d.p_star), tilt_off_truth_deg=tilt, rounds=len(d.rounds), seconds=seconds,
               made_contacts=int(np.asarray(made.contact).sum()))
    print(row, flush=True)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", nargs="+", default=list(FAMILY), choices=list(FAMILY))
    ap.add_argument("--rounds", type=int, default=fm.DesignOptions().rounds)
    ap.add_argument("--margin", type=float, default=0.03, help="least distance of the crop to a board, m")
    ap.add_argument("--keep", type=Path, default=None, help="write each design into KEEP/<target>")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "reachable.json")
    args = ap.parse_args()
    rows = [run_target(n, args.rounds, args.margin, args.keep) for n in args.targets]
    write_json(args.out, dict(pose_rotvec_rad=POSE[0].tolist(), pose_shift_m=POSE[1].tolist(),
                              margin_m=args.margin, rounds=args.rounds, targets=rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
