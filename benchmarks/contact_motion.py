"""Does the frozen-contact model predict the machine when a board moves?

    python benchmarks/contact_motion.py [--delta 0.001]

The design loop optimises with the contact set of one deflation frozen: when a
board moves, the membrane stuck on it is moved by a model and the rest
re-solved. The machine instead deflates afresh and the membrane sticks wherever
it touches the moved board. This benchmark moves board 0 of the default scene
(default resolution; the base deflation is recorded, for the contact-history tangent)
by ``--delta`` m outward (x) and upward
(y), re-deflates from scratch (the truth; cached in
``benchmarks/results/contact_motion_runs/``), and compares the panel region with
the frozen-contact prediction of each model of how the stuck vertices follow
(``DesignOptions.ablation.contact_motion`` implements the first three,
:func:`flexmold_jax.design.parametrization.contact_follow`):

* ``rigid``: they translate with the board;
* ``normal``: each moves along its own pipe normal n by n.delta (no sliding on the pipe);
* ``hybrid``: the vertical part of delta is carried rigidly, the horizontal part as ``normal``;
* ``hybrid_m`` (benchmark only): as ``hybrid`` with the mean pipe normal of the board's contact
  band in place of the vertical;
* ``history``: the stuck vertices move as the derivative of the whole deflation says
  (:func:`flexmold_jax.machine.history.support_tangent`: through the contact history,
  with its event sequence fixed), the rest re-solved (``ablation.contact_motion = "history"``);
  ``history_linear``: the membrane's own tangent, no re-solve;
* ``rigid_slide``, ``normal_slide`` (benchmark only): as ``rigid`` / ``normal``, and the stuck
  material itself shifts with the board: the rest positions of the stuck vertices move by
  ``kappa`` times the horizontal part of delta (kappa = 1 and 0.5), as if fresh material stuck
  on the side the board moved toward (the membrane's rest shape is differentiable, so such a
  model could be optimised through).

Writes benchmarks/results/contact_motion.json (mean panel displacement, and the
mean and max distance between prediction and truth, mm).
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

import flexmold_jax as fm
from flexmold_jax.design.parametrization import contact_follow
from flexmold_jax.machine import ContactConfig, Support, default_scene, deflate, segment_distances
from flexmold_jax.machine.deflate import panel_load
from flexmold_jax.machine.history import support_nodes, support_tangent
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]


def follow(n, delta, mbar):
    """Per model: displacements (k, 3) of the k stuck vertices with pipe normals n (k, 3), and the
    shift (3,) of their rest positions."""
    out = {model: contact_follow(n, model) @ delta for model in ("rigid", "normal", "hybrid")}
    carried = (mbar @ delta) * mbar  # "hybrid" about the mean band normal instead of the vertical
    out["hybrid_m"] = carried + contact_follow(n, "normal") @ (delta - carried)
    out = {model: (u, np.zeros(3)) for model, u in out.items()}
    horizontal = delta * np.array([1.0, 0.0, 1.0])
    out["rigid_slide"] = (out["rigid"][0], horizontal)
    out["normal_slide"] = (out["normal"][0], 0.5 * horizontal)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--delta", type=float, default=1e-3, help="board displacement, m")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "contact_motion.json")
    args = ap.parse_args()
    scene = default_scene(contact=ContactConfig(reuse_factor=False, exact_pins=False))  # as the stored runs
    t = time.perf_counter()
    base = deflate(scene, record=True)
    t_base = time.perf_counter() - t
    t = time.perf_counter()
    T, dX = support_tangent(scene, base, final_state=True)
    t_tangent = time.perf_counter() - t
    pinned = base.pinned
    nodes = support_nodes(scene)[0]
    on_board0 = np.arange(nodes.shape[0]) < len(scene.supports[0].array)
    mesh, mat, load = scene.mesh, scene.material_model, panel_load(scene)
    x0, panel = base.x, scene.panel_mask()
    _, foot, seg = segment_distances(x0, scene.segments[0])
    board = np.asarray(base.contact) & (scene.segments[1][np.asarray(seg)] == 0)
    n = x0[board] - np.asarray(foot)[board]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    mbar = n.mean(0) / np.linalg.norm(n.mean(0))
    cache = args.out.parent / "contact_motion_runs"
    cache.mkdir(parents=True, exist_ok=True)
    out = dict(delta_m=args.delta, board_contacts=int(board.sum()), mean_normal=mbar.tolist(), base_deflation_s=t_base,
               tangent_s=t_tangent, tangent_columns=int(T.shape[2]), projections=len(base.history), cases={})
    for axis, name in ((0, "outward"), (1, "upward")):
        delta = np.zeros(3)
        delta[axis] = args.delta
        path = cache / f"board0_{name}_{args.delta:g}.npz"
        if not path.exists():
            sup = list(scene.supports)
            sup[0] = Support(tuple(map(tuple, (sup[0].array + delta).tolist())), sup[0].radius)
            t = time.perf_counter()
            r = deflate(dataclasses.replace(scene, supports=tuple(sup)))
            np.savez(path, x=r.x, contact=r.contact, time=time.perf_counter() - t)
        truth = np.load(path)
        true = truth["x"] - x0
        row = dict(deflation_s=float(truth["time"]), true_mean_mm=float(np.linalg.norm(true[panel], axis=1).mean() * 1e3),
                   true_dy_mm=float(true[panel][:, 1].mean() * 1e3),
                   contact_changes=int((np.asarray(truth["contact"]) != np.asarray(base.contact)).sum()), models={})
        theta = np.where(on_board0[:, None], delta, 0.0).ravel()
        models = follow(n, delta, mbar)
        models["history"] = ((T @ theta)[base.contact], np.zeros(3))
        for model, (u, shift) in models.items():
            xs, rest = x0.copy(), mesh.V_rest.copy()
            if model == "history":
                xs[base.contact] += u
            else:
                xs[board] += u
            rest[board] += shift
            sol = fm.solve_equilibrium(mesh.with_rest(rest), mat, xs, pinned, scene.pressure, scene.gravity,
                                       load=load, throw=True)
            pred = sol.x - x0
            e = np.linalg.norm(pred[panel] - true[panel], axis=1) * 1e3
            row["models"][model] = dict(pred_dy_mm=float(pred[panel][:, 1].mean() * 1e3), err_mean_mm=float(e.mean()),
                                        err_max_mm=float(e.max()))
        pred = dX @ theta
        e = np.linalg.norm(pred[panel] - true[panel], axis=1) * 1e3
        row["models"]["history_linear"] = dict(pred_dy_mm=float(pred[panel][:, 1].mean() * 1e3),
                                               err_mean_mm=float(e.mean()), err_max_mm=float(e.max()))
        out["cases"][name] = row
        print(f"{name:8s}: machine {row['true_dy_mm']:+.3f} mm (mean dy); " + ", ".join(
            f"{k} {v['pred_dy_mm']:+.3f} (error {v['err_mean_mm']:.3f} / {v['err_max_mm']:.3f})"
            for k, v in row["models"].items()))
    write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
