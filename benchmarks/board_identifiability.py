"""Can a design recover the boards? The forward map's gain along its weakest board motion.

    python benchmarks/board_identifiability.py [--move 0.0003] [--band-edge 0.004]

The reachable problem's scene (tests/test_design.py, boards 15 mm short of the corners) on the
banded mesh, where the machine responds smoothly to its boards (benchmarks/lift_response.py).
Every board is moved by ``--move`` in two ways, each a deflation from scratch:

* ``outward``: horizontally, away from the panel, across its centerline;
* ``up``: vertically.

For each, the panel's response is the signed distance of the base membrane's panel points
(|x|, |z| <= 90 mm) to the moved membrane, per metre of move (the closest-point distance the
design's objective measures; signed by the moved face's +y normal). The two responses span a
plane of board motions; their 2 x 2 Gram matrix gives the largest and smallest gain (the mean
absolute panel change per unit move, in RMS sense) and the weakest combination. A third
deflation moves the boards along that combination by ``--move`` to check the linear
prediction against the machine itself. The same analysis is repeated with what a re-fit of the
panel's pose (the design's 3 DOF: translation along y, rotations about x and z) absorbs removed
from each response, linearised.

The weakest gain bounds what any design can recover: boards off by b along that motion change
the panel by about gain * b, so recovering them within 0.1 mm needs the re-simulated panel
right to gain * 0.1 mm. Writes benchmarks/results/board_identifiability.json.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from flexmold_jax.design.objective import closest_points
from flexmold_jax.machine import deflate
from flexmold_jax.machine.scene import _across
from flexmold_jax.output import write_json
from design_ablation import reachable_scene, shifted

ROOT = Path(__file__).resolve().parents[1]


def moved(scene, outward, up):
    """``scene`` with every board moved ``outward`` (horizontally, away from the origin, across its
    centerline) and ``up``, m."""
    shifts = []
    for s in scene.supports:
        centre = s.array.mean(0)
        axis = _across(s.array)  # the board stands on the plane x or z = const
        shift = np.array([0.0, up, 0.0])
        shift[axis] = outward * np.sign(centre[axis])
        shifts.append(shift)
    return shifted(scene, shifts)


def closest_with_normals(points, x, F):
    """Closest points of ``points`` on the mesh (x, F) and the unit normals there (+y side), (k, 3) each."""
    corr = closest_points(x, F, points)
    tri = np.asarray(x)[np.asarray(F)[np.asarray(corr.face)]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return np.einsum("ij,ijk->ik", np.asarray(corr.bary), tri), n * np.sign(n[:, 1:2]) / np.linalg.norm(n, axis=1,
                                                                                                        keepdims=True)


def signed_distances(points, x, F):
    """(k,) signed distance of ``points`` to the mesh (x, F), m: + above (the face normal's +y side)."""
    proj, n = closest_with_normals(points, x, F)
    return np.einsum("ij,ij->i", points - proj, n)


def pose_modes(points, normals):
    """(k, 3) normal displacement of the points per unit pose change of the design's 3 DOF
    (translation along y; rotations about x and z, about the origin)."""
    ex, ez = np.eye(3)[0], np.eye(3)[2]
    return np.stack([normals[:, 1], np.einsum("ij,ij->i", np.cross(ex, points), normals),
                     np.einsum("ij,ij->i", np.cross(ez, points), normals)], 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--move", type=float, default=3e-4, help="board move per direction, m")
    ap.add_argument("--band-edge", type=float, default=0.004, help="mesh edge across the boards, m")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "board_identifiability.json")
    args = ap.parse_args()
    d = args.move
    scene = reachable_scene(edge=0.02, band_edge=args.band_edge)
    t0 = time.perf_counter()
    base = deflate(scene)
    seconds = time.perf_counter() - t0
    F = scene.mesh.F
    pts = base.x[(np.abs(base.x[:, 0]) <= 0.09) & (np.abs(base.x[:, 2]) <= 0.09)]
    response = lambda o, u: -signed_distances(pts, deflate(moved(scene, o, u)).x, F) / d  # panel move per m
    J = np.stack([response(d, 0.0), response(0.0, d)], 1)  # (k, 2): outward, up
    Q, _ = np.linalg.qr(pose_modes(pts, closest_with_normals(pts, base.x, F)[1]))
    J_pose = J - Q @ (Q.T @ J)  # what an ICP re-fit of the panel's pose leaves of each response
    w, V = np.linalg.eigh(J.T @ J / len(pts))  # ascending
    weak = V[:, 0] * np.sign(V[1, 0] or 1.0)  # (outward, up) of unit length
    predicted = np.abs(J @ weak).mean()
    check_dx = response(d * weak[0], d * weak[1])
    check = np.abs(check_dx).mean()
    gains = np.sqrt(w)
    w_p, V_p = np.linalg.eigh(J_pose.T @ J_pose / len(pts))
    weak_p = V_p[:, 0] * np.sign(V_p[1, 0] or 1.0)
    out = dict(problem="tests/test_design.py reachable scene", band_edge_m=args.band_edge,
               vertices=int(scene.mesh.n_vertices), panel_points=int(len(pts)), move_m=d, deflation_s=seconds,
               mean_abs_gain=dict(outward=float(np.abs(J[:, 0]).mean()), up=float(np.abs(J[:, 1]).mean())),
               rms_gain=dict(strongest=float(gains[1]), weakest=float(gains[0])),
               weakest_motion=dict(outward=float(weak[0]), up=float(weak[1]),
                                   angle_from_horizontal_deg=float(np.degrees(np.arctan2(weak[1], weak[0])))),
               weakest_mean_abs_gain=dict(predicted=float(predicted), deflated=float(check)),
               panel_accuracy_for_0_1_mm_boards_mm=float(check * 0.1),
               pose_refitted=dict(mean_abs_gain=dict(outward=float(np.abs(J_pose[:, 0]).mean()),
                                                     up=float(np.abs(J_pose[:, 1]).mean())),
                                  rms_gain=dict(strongest=float(np.sqrt(w_p[1])), weakest=float(np.sqrt(w_p[0]))),
                                  weakest_motion=dict(outward=float(weak_p[0]), up=float(weak_p[1])),
                                  weakest_mean_abs_gain=float(np.abs(J_pose @ weak_p).mean())))
    print(f"mean |panel change| per unit move: outward {out['mean_abs_gain']['outward']:.3f}, up "
          f"{out['mean_abs_gain']['up']:.3f}; weakest motion (outward {weak[0]:.3f}, up {weak[1]:.3f}): "
          f"{predicted:.4f} predicted, {check:.4f} deflated; boards within 0.1 mm need the panel within "
          f"{check * 0.1 * 1e3:.2f} um")
    pr = out["pose_refitted"]
    print(f"with the pose re-fitted: outward {pr['mean_abs_gain']['outward']:.4f}, up {pr['mean_abs_gain']['up']:.4f}; "
          f"weakest (outward {weak_p[0]:.3f}, up {weak_p[1]:.3f}): {pr['weakest_mean_abs_gain']:.4f}")
    write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
