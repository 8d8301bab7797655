"""Design-loop ablation on a reachable target: optimisers, smoothing, parameterisation.

    python benchmarks/design_ablation.py [--steps 15] [--out benchmarks/results/design_ablation.json]

The target is a membrane the machine made (default scene with boards 15 mm short
of the corners, as in tests/test_design.py, and known boards); the
design starts from boards lifted or lowered by up to 0.8 mm, pose and pressure
held at their true values (as in tests/test_design.py). Compared:

* Gauss-Newton (Levenberg-Marquardt in the smoothing metric) on the curve nodes (the tests' optimiser),
* the paper's smoothed gradient descent (Eq. 16, the library default) on curve nodes and on free vertices,
* optax L-BFGS and Adam on the free vertices without smoothing (the ablation of Sec. 5.4.2);
  Adam with its default step (0.2 mm per DOF) and a quarter of it. Its steps are not
  backtracked, and like every variant it stops at the first step that gains less than
  ``rel_tol`` (here: one that does not lower D).

Reported per variant: accepted steps, optimisation time, final MAE/MAX, the
re-simulated (verification) MAE, and the roughness of the extracted curves
(RMS second difference of the centerline nodes, mm).

The reachable-target studies (this one, ``trust_region.py``, ``lift_response.py``,
``board_identifiability.py``) vary one thing at a time against the plain frozen-contact loop:
``plain_options`` (``PLAIN_DESIGN``, ``PLAIN_ABLATION``) and ``PLAIN_CONTACT`` switch off the recommended extras that ``DesignOptions()``
and ``ContactConfig()`` default to (trust radius, "hybrid" contact motion, board-height search,
carried Cholesky factors), as the stored results were made.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from flexmold_jax.design import Ablations, DesignOptions, Target, optimize_supports
from flexmold_jax.machine import ContactConfig, MembraneConfig, Support, deflate, default_scene, square_supports
from flexmold_jax.output import write_json

ROOT = Path(__file__).resolve().parents[1]
PLAIN_DESIGN = dict(trust_radius=None, final_trust_radius=None, h0="eq7", reuse_factor=False)
PLAIN_ABLATION = dict(contact_motion="rigid")
PLAIN_CONTACT = dict(reuse_factor=False, exact_pins=False)


def plain_options(**kw) -> DesignOptions:
    """``DesignOptions`` of the plain frozen-contact loop with ``kw`` on top (``ablation``: a dict of
    :class:`Ablations` fields, merged with ``PLAIN_ABLATION``)."""
    ablation = Ablations(**{**PLAIN_ABLATION, **kw.pop("ablation", {})})
    return DesignOptions(**{**PLAIN_DESIGN, **kw, "ablation": ablation})

VARIANTS = {  # DesignOptions fields; "ablation": Ablations fields
    "gauss-newton (curve)": dict(ablation=dict(optimizer="gauss-newton")),
    "smoothed descent (curve)": dict(ablation=dict(optimizer="gradient")),
    "smoothed descent (vertex, paper)": dict(ablation=dict(optimizer="gradient", parametrization="vertex")),
    "lbfgs (vertex, no smoothing)": dict(ablation=dict(optimizer="lbfgs", parametrization="vertex"), smoothing=0.0),
    "adam (vertex, no smoothing)": dict(ablation=dict(optimizer="adam", parametrization="vertex"), smoothing=0.0),
    "adam, lr 5e-5 (vertex, no smoothing)": dict(ablation=dict(optimizer="adam", parametrization="vertex",
                                                               learning_rate=5e-5), smoothing=0.0),
}


def reachable_scene(edge=0.015, band_edge=None):
    """The scene of the reachable problem (as in tests/test_design.py): boards 15 mm short of the
    corners. ``band_edge``: mesh edge across the boards, m (None: no bands, as in the tests)."""
    return default_scene(membrane=MembraneConfig(edge=edge, coarse_edge=0.03, fine_half_size=0.16, band_edge=band_edge),
                         supports=square_supports(corner_gap=0.015), contact=ContactConfig(**PLAIN_CONTACT))


def shifted(scene, shifts):
    """``scene`` with board i moved by the vector shifts[i] (3,), m."""
    return dataclasses.replace(scene, supports=tuple(Support(tuple(map(tuple, (s.array + np.asarray(d)).tolist())), s.radius)
                                                     for s, d in zip(scene.supports, shifts)))


def lifted(scene, lifts):
    """``scene`` with board i raised by lifts[i], m."""
    return shifted(scene, [(0.0, d, 0.0) for d in lifts])


def reachable_problem(edge=0.015, pose=None, band_edge=None):
    """(true scene, start scene with wrong boards, target). ``pose``: (R, t), the target's panel frame
    moved by it (machine = R y + t); None: the identity. ``band_edge``: as :func:`reachable_scene`."""
    scene = reachable_scene(edge, band_edge)
    truth = deflate(scene)
    inside = (np.abs(truth.x[:, 0]) <= 0.09) & (np.abs(truth.x[:, 2]) <= 0.09)
    start = lifted(scene, (0.0008, -0.0005, 0.0004, 0.0))
    if pose is None:
        return scene, start, Target(truth.x[inside])
    R, t = pose
    return scene, start, Target((truth.x[inside] - t) @ R, R, t)


def roughness_mm(curves) -> float:
    return float(np.sqrt(np.mean(np.concatenate([np.sum(np.diff(c, 2, axis=0) ** 2, axis=1) for c in curves]))) * 1e3)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "design_ablation.json")
    args = ap.parse_args()
    truth_scene, start, target = reachable_problem()
    rows = []
    for name, kw in VARIANTS.items():
        opts = plain_options(max_steps=args.steps, rounds=1, verify=True, optimize_pressure=False, icp=False,
                             rel_tol=1e-6, **kw)
        t = time.perf_counter()
        d = optimize_supports(start, target, opts)
        m, v = d.metrics["optimized"], d.metrics["verification_fixed_pose"]
        rows.append(dict(variant=name, options=kw, steps=len(d.history) - 1, optimize_s=d.timings["optimize"],
                         total_s=time.perf_counter() - t, mae_mm=m["mae_mm"], max_mm=m["max_mm"],
                         verification_mae_mm=v["mae_mm"], verification_max_mm=v["max_mm"],
                         curve_roughness_mm=roughness_mm(d.curves),
                         truth_roughness_mm=roughness_mm([s.array for s in truth_scene.supports]),
                         mae_history_mm=[h["mae_mm"] for h in d.history]))
        print(f"{name:34s} steps {rows[-1]['steps']:3d}  opt {rows[-1]['optimize_s']:6.1f} s  MAE {m['mae_mm']:.4f} mm"
              f"  verified {v['mae_mm']:.4f} mm  roughness {rows[-1]['curve_roughness_mm']:.4f} mm", flush=True)
    write_json(args.out, dict(steps=args.steps, runs=rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
