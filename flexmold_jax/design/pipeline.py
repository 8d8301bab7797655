"""Inverse design of the mold, end to end: :func:`design_mold` (paper Sec. 4.2-5.4).

:func:`design_mold` turns a target panel into support centerlines, an optimal
pressure p* and a panel pose:

1. Weingarten initialisation (Sec. 4.2, :func:`initial_design`): the fit, four
   section-plane supports, h0 (Eq. 7), the bounding-box rotation and the initial pose.
2. The start (:mod:`.search`): deflate onto the supports, fit the pose, find p*
   (Eq. 11) on the frozen-contact model; with ``h0 = "search"`` at each height tried.
3. The rounds (:mod:`.rounds`): local-global steps (ICP, adjoint gradient,
   smoothing, relax), curve extraction, and a verification re-simulation from
   scratch, reported beside the optimised result.

Choices where the paper is silent or ambiguous (docs/design.md):

* ``h0``: Eq. 7 uses rho = lambda/mu; on the four test panels the fitted lambda/mu
  is below half the membrane span, where Eq. 7 has no real value. It is clipped to
  ``max_h0``, and the recommended ``"search"`` moves the boards from there while p*
  sits at a bound of the machine's pressure range.
* ``lambda_s`` (Eq. 16): the paper sets it to "the mean edge length" with an
  unstated Laplacian. Here L is the metric graph Laplacian (edge weights 1/|e|^2)
  and ``lambda_s = (smoothing * mean edge)^2``.
* The interior sub-problem holds the vertices outside the contact ring fixed; the
  verification re-simulation measures what that costs.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..machine.scene import MachineScene
from .options import DesignOptions
from .pressure import Target
from .result import DesignResult
from .rounds import optimize_supports
from .search import chosen_lift, pipes
from .supports import InitialSupports, initial_supports
from .weingarten import WeingartenFit, weingarten_fit

__all__ = ["MIN_PANEL_SIZE", "design_mold", "initial_design", "check_panel_size", "panel_footprint"]

MIN_PANEL_SIZE = 0.02
"""The smallest panel side, in plan, that a design takes on, m (20 mm)."""


def panel_footprint(panel) -> tuple[float, float]:
    """(x, z) extent in plan of ``panel`` in its frame, m (a 9 x 9 parameter grid, NumPy)."""
    u = np.linspace(0.0, 1.0, 9)
    x, z = np.ptp(panel.surface.grid_derivatives(u, u, 0)[(0, 0)].reshape(-1, 3)[:, [0, 2]], axis=0)
    return float(x), float(z)


def check_panel_size(panel, scene: MachineScene):
    """Refuse a panel that is smaller in plan than :data:`MIN_PANEL_SIZE` or larger than ``scene``'s
    membrane (ValueError naming both sizes; the usual cause is a file in millimetres or kilometres)."""
    x, z = panel_footprint(panel)
    m = scene.membrane
    if min(x, z) < MIN_PANEL_SIZE or x > m.width or z > m.depth:
        raise ValueError(f"the panel spans {x * 1e3:.4g} x {z * 1e3:.4g} mm in plan; the machine makes panels from "
                         f"{MIN_PANEL_SIZE * 1e3:g} mm up to its membrane's {m.width * 1e3:g} x {m.depth * 1e3:g} mm "
                         "(panel files are read in metres)")


def initial_design(panel, scene: MachineScene, options: DesignOptions | None = None, fit: WeingartenFit | None = None
                   ) -> tuple[MachineScene, InitialSupports, WeingartenFit, float]:
    """Weingarten initialisation in machine coordinates (``fit``: the panel's Weingarten fit, if the
    caller has it; default: fitted here).

    Returns (scene with the initial supports and the mesh bands placed around them,
    :class:`InitialSupports` (with the h0 used), :class:`WeingartenFit`, the h0 of
    Eq. 7 before clipping, m).
    """
    opts = options or DesignOptions()
    check_panel_size(panel, scene)
    fit = weingarten_fit(panel, opts.weingarten) if fit is None else fit
    init = initial_supports(fit, panel, membrane_size=(scene.membrane.width, scene.membrane.depth),
                            contact_radius=scene.contact_radius(0), plane_offset=opts.weingarten.plane_offset,
                            samples=opts.curve_samples)
    h0_eq7 = init.h0
    h0 = min(h0_eq7, opts.max_h0) if opts.h0 in ("eq7", "search") else float(opts.h0)
    lift = np.array([0.0, h0 - h0_eq7, 0.0])
    init = dataclasses.replace(init, curves=[c + lift for c in init.curves], t=init.t + lift, h0=h0)
    posed = Target.from_panel(panel, init.R, init.t, samples=9).posed
    half = np.max(np.abs(posed[:, [0, 2]]), axis=0)
    supports = pipes(init.curves, scene.board_radius)
    scene = dataclasses.replace(scene, supports=supports, membrane=scene.membrane.with_bands(supports),
                                panel_half_size=(float(half[0]), float(half[1])))
    return scene, init, fit, h0_eq7


def design_mold(panel, scene: MachineScene, options: DesignOptions | None = None, *,
                checkpoint=None, resume: bool = False) -> DesignResult:
    """Design support curves, p* and pose for ``panel`` on the machine ``scene``.

    Weingarten initialisation (:func:`initial_design`), then
    :func:`~flexmold_jax.design.optimize_supports`.

    Args:
        panel: a :class:`~flexmold_jax.geometry.panels.Panel` (or its B-spline surface), panel frame, m.
        scene: the machine (membrane, material, schedule, contact); its supports are replaced.
        options: :class:`DesignOptions` (default: the recommended settings).
        checkpoint: path of an ``.npz`` file written atomically as the design goes
            (:mod:`.checkpoint`).
        resume: continue from ``checkpoint`` if it exists.

    Returns:
        :class:`DesignResult` (metrics of the optimised and of the verified design).
    """
    opts = options or DesignOptions()
    t0 = time.perf_counter()
    scene0, init, fit, h0_eq7 = initial_design(panel, scene, opts)
    target = Target.from_panel(panel, init.R, init.t, samples=opts.target_samples)
    seconds = time.perf_counter() - t0
    design = optimize_supports(scene0, target, opts, checkpoint=checkpoint, resume=resume)
    timings = dict(design.timings, weingarten=seconds, total=design.timings["total"] + seconds)
    return dataclasses.replace(design, timings=timings, init=init, fit=fit,
                               h0=float(init.h0 + chosen_lift(design.h0_search)), h0_eq7=float(h0_eq7))
