"""Targets the machine itself made, designed again as a user would: how close the loop comes.

    python benchmarks/reachable.py [--targets square twisted skewed skewed-gaps] [--rounds 2]
                                   [--design KEY=VALUE ...] [--ablation KEY=VALUE ...] [--from-truth]
                                   [--save-verified DIR] [--out benchmarks/results/reachable.json]
    python benchmarks/reachable.py --compare A.npz B.npz

Each target of the family deflates a scene of the default machine at the default resolution
(boards below; pressure ``p_true``), crops the panel region well inside the boards (vertices at
least ``--margin`` from every board centerline in plan, inside a 200 x 200 mm square), moves it
by a known rigid motion (``POSE``: panel = A x + b), writes it as a PLY mesh and loads it with
:func:`flexmold_jax.load_panel` (the 8 x 8 B-spline fit a user's mesh gets), then designs it with
``design_mold(panel, default_scene(), DesignOptions(rounds=..., **design))``
(:mod:`flexmold_jax.design.reachable` builds the targets). Per target it records:

* the representation error: the fitted surface against the membrane it came from (the loader's
  ``fit_rms``, ``fit_max``: the cropped mesh's vertices to the surface), and the mean and largest
  distance of the surface's 81 x 81 samples to the whole made membrane's triangles (where the
  surface runs past the crop, against the membrane's own continuation), also over its inner half;
* the start (Weingarten at p*), optimised and verified MAE / MAX, mm, and every round's;
* where the verified errors sit: mean over the inner half of the panel, and the largest error's
  position (distance to the nearest corner of the panel's footprint);
* p* against ``p_true``, the design's pose against the truth (the angle between the true and the
  designed machine vertical in the panel frame, degrees), and how far the designed boards lie from
  the true ones carried into the design's frame (mean and largest distance of the true
  centerlines' points to the designed ones, mm).

``--from-truth`` starts the loop at the truth instead (the true boards on a mesh made around them,
``p_true``, the true pose; :func:`~flexmold_jax.design.optimize_supports` with the options): what
the loop does at the design it should find. ``--save-verified DIR`` writes each verified membrane
(``DIR/<target>.npz``) and ``--compare`` measures two such files against each other (the same target
designed twice, e.g. with ``FLEXMOLD_BLAS_THREADS=1`` and ``2``): the difference of the distances to
the target per target sample, the board curves' largest difference, and, where the two meshes are
the same, the vertices' distance over the panel in the machine frame.

The family (``FAMILY``): "square", the default four-piece frame (boards meeting at the corners);
"twisted", the same square with its corners at alternating heights and 15 mm gaps; "skewed", a
skewed quadrilateral (sides 6-12 degrees off the axes) with meeting corners and sagging boards;
"skewed-gaps", the boards of ``experiments/configs/skewed_scene.toml`` (twisted, sagging, 15 mm
gaps). Writes JSON (``--out``), one record per target, and the designs' folders under
``--keep`` if given.
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

import flexmold_jax as fm
from flexmold_jax.design.metrics import distances
from flexmold_jax.design.pressure import Target
from flexmold_jax.design.reachable import made_target, quad_supports, write_target_mesh
from flexmold_jax.design.search import support_height
from flexmold_jax.experiment import design_overrides
from flexmold_jax.geometry.polyline import closest_on_polyline
from flexmold_jax.machine import default_scene, square_supports
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]
POSE = (np.array([0.012, 0.06, -0.009]), np.array([0.01, -0.035, 0.006]))  # rotation vector (rad), shift (m)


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


def make_target(name: str, margin: float):
    """The family's target ``name``: its :class:`~flexmold_jax.design.reachable.MadeTarget` and the
    panel a user gets from its PLY file."""
    supports, p_true = FAMILY[name][0](), FAMILY[name][1]
    made = made_target(default_scene(supports=supports, pressure=p_true), margin=margin, rotvec=POSE[0],
                       shift=POSE[1])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.ply"
        write_target_mesh(made, path)
        return made, fm.load_panel(path)


def boards_off_truth(made, curves, R, t) -> list:
    """Per true board, (mean, max) distance in mm of its centerline's points, carried into a
    design's machine frame (its pose (R, t)), to the nearest of its centerlines ``curves``."""
    carry = lambda X: (X - made.t) @ (R @ made.R.T).T + t  # truth machine -> panel -> design machine
    out = []
    for s in made.scene.supports:
        d = min((closest_on_polyline(np.asarray(c), carry(s.array)).distance * 1e3 for c in curves),
                key=lambda d: d.mean())
        out.append([float(d.mean()), float(d.max())])
    return out


def run_target(name: str, opts, margin: float, keep: Path | None, from_truth: bool, save: Path | None):
    made, panel = make_target(name, margin)
    A, b = made.R.T, -made.R.T @ made.t  # panel = A machine + b
    # the fitted surface's samples against the whole made membrane (in the panel frame): where the
    # surface runs past the cropped mesh, it is measured against the membrane's own continuation
    S = Target.from_panel(panel, samples=81).points
    F_made = made.scene.mesh.F
    rep = distances(made.deflation.x @ A.T + b, F_made, S)
    lo, hi = S.min(0), S.max(0)
    rep_inner = np.all(np.abs(S[:, [0, 2]] - (lo + hi)[[0, 2]] / 2) <= (hi - lo)[[0, 2]] / 4, axis=1)
    t = time.perf_counter()
    if from_truth:
        target = Target.from_panel(panel, made.R, made.t, samples=opts.target_samples)
        d = fm.optimize_supports(made.scene, target, dataclasses.replace(opts, h0=support_height(made.scene)))
    else:
        d = fm.design_mold(panel, default_scene(), opts)
    seconds = time.perf_counter() - t
    if keep is not None:
        fm.write_design(d, keep / name)
    R, tv = (np.asarray(v) for v in d.verification_pose)
    posed = d.target.points @ R.T + tv
    err = distances(d.verification.x, d.scene.mesh.F, posed) * 1e3
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        np.savez(save / f"{name}.npz", x=d.verification.x, F=d.scene.mesh.F, R=R, t=tv, points=d.target.points,
                 curves=np.stack([np.asarray(c) for c in d.curves]))
    Q = d.target.points
    lo, hi = Q.min(0), Q.max(0)
    inner = np.all(np.abs(Q[:, [0, 2]] - (lo + hi)[[0, 2]] / 2) <= (hi - lo)[[0, 2]] / 4, axis=1)
    corners = np.array([[lo[0], lo[2]], [lo[0], hi[2]], [hi[0], lo[2]], [hi[0], hi[2]]])
    worst = int(np.argmax(err))
    up_true, up_design = A @ np.array([0.0, 1.0, 0.0]), R.T @ np.array([0.0, 1.0, 0.0])
    tilt = float(np.degrees(np.arccos(np.clip(up_true @ up_design, -1.0, 1.0))))
    m = d.metrics
    row = dict(target=name, p_true_pa=made.pressure, n_target_vertices=len(made.points),
               fit_rms_mm=panel.fit_rms * 1e3, fit_max_mm=panel.fit_max * 1e3,
               representation_mean_mm=float(np.mean(rep) * 1e3), representation_max_mm=float(np.max(rep) * 1e3),
               representation_inner_half_max_mm=float(np.max(rep[rep_inner]) * 1e3),
               start=[m["initial"]["mae_mm"], m["initial"]["max_mm"]],
               optimized=[m["optimized"]["mae_mm"], m["optimized"]["max_mm"]],
               verified=[m["verification"]["mae_mm"], m["verification"]["max_mm"]],
               rounds_verified=[None if r.get("verification") is None else
                                [r["verification"]["mae_mm"], r["verification"]["max_mm"]] for r in d.rounds],
               rounds_moved_mm=[None if r.get("moved_m") is None else r["moved_m"] * 1e3 for r in d.rounds],
               verified_inner_half_mean_mm=float(err[inner].mean()),
               largest_error_mm=float(err[worst]),
               largest_error_to_corner_mm=float(np.linalg.norm(corners - Q[worst, [0, 2]], axis=1).min() * 1e3),
               p_star_pa=float(d.p_star), tilt_off_truth_deg=tilt,
               boards_off_truth_mm=boards_off_truth(made, d.curves, R, tv),
               rounds=len(d.rounds), seconds=seconds, made_contacts=int(np.asarray(made.deflation.contact).sum()))
    print(row, flush=True)
    return row


def compare(a_path: Path, b_path: Path) -> dict:
    """Two verified membranes of one target (``--save-verified`` files) against each other, mm."""
    a, b = np.load(a_path), np.load(b_path)
    da = distances(a["x"], a["F"], a["points"] @ a["R"].T + a["t"])
    db = distances(b["x"], b["F"], b["points"] @ b["R"].T + b["t"])
    out = dict(distance_to_target_diff_mean_mm=float(np.abs(da - db).mean() * 1e3),
               distance_to_target_diff_max_mm=float(np.abs(da - db).max() * 1e3),
               curves_apart_max_mm=float(np.abs(a["curves"] - b["curves"]).max() * 1e3))
    if a["x"].shape == b["x"].shape and np.array_equal(a["F"], b["F"]):  # the same mesh: vertex by vertex
        P = a["points"] @ a["R"].T + a["t"]
        lo, hi = P.min(0)[[0, 2]], P.max(0)[[0, 2]]
        over = np.all((a["x"][:, [0, 2]] >= lo) & (a["x"][:, [0, 2]] <= hi), axis=1)
        dv = np.linalg.norm(a["x"] - b["x"], axis=1)[over] * 1e3
        out.update(machine_frame_apart_mean_mm=float(dv.mean()), machine_frame_apart_max_mm=float(dv.max()))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", nargs="+", default=list(FAMILY), choices=list(FAMILY))
    ap.add_argument("--rounds", type=int, default=fm.DesignOptions().rounds)
    ap.add_argument("--design", nargs="*", default=[], metavar="KEY=VALUE", help="DesignOptions fields")
    ap.add_argument("--ablation", nargs="*", default=[], metavar="KEY=VALUE", help="Ablations fields")
    ap.add_argument("--from-truth", action="store_true", help="start the loop at the true boards, p and pose")
    ap.add_argument("--margin", type=float, default=0.03, help="least distance of the crop to a board, m")
    ap.add_argument("--keep", type=Path, default=None, help="write each design into KEEP/<target>")
    ap.add_argument("--save-verified", type=Path, default=None, help="write each verified membrane to DIR/<target>.npz")
    ap.add_argument("--compare", nargs=2, type=Path, default=None, metavar=("A", "B"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "reachable.json")
    args = ap.parse_args()
    if args.compare:
        print(compare(*args.compare))
        return
    base = fm.DesignOptions(rounds=args.rounds, progress=False)
    ablation = dataclasses.replace(base.ablation, **design_overrides(args.ablation, base.ablation))
    opts = dataclasses.replace(base, ablation=ablation, **design_overrides(args.design, base))
    rows = [run_target(n, opts, args.margin, args.keep, args.from_truth, args.save_verified) for n in args.targets]
    write_json(args.out, dict(pose_rotvec_rad=POSE[0].tolist(), pose_shift_m=POSE[1].tolist(),
                              margin_m=args.margin, rounds=args.rounds, design=args.design, ablation=args.ablation,
                              from_truth=args.from_truth, targets=rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
