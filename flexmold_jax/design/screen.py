"""Before a design: can the machine make this panel? A quick report from the initialisation alone.

:func:`check_panel` runs what :func:`~flexmold_jax.design.design_mold` runs before its first
deflation (the Weingarten fit, the section-plane supports, h0 and the scene built around them,
Sec. 4.2) and reports, in about a second per panel after compilation:

* the panel's curvature (Gaussian K and mean H ranges, whether K takes both signs);
* how well a Weingarten surface (Eq. 4, the shapes a pressurised membrane makes) fits it: the
  closest-point distance of the panel to the fitted surface (rms, max) and the relation's
  residual; this is the start's predicted error, since the deflated membrane can at best be such
  a surface;
* whether the initial supports fit the machine: what the initialisation itself rejects (a panel
  smaller than 20 mm or larger than the membrane, boards whose pipes leave the membrane's
  footprint, boards crossing), and h0 inside
  ``DesignOptions.h0_range`` (and whether Eq. 7 was clipped).

Nothing is simulated: a full design still decides. ``flexmold panels --check`` prints it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..geometry.panels import measure
from ..machine.scene import MachineScene
from .options import DesignOptions
from .pipeline import check_panel_size, initial_design, panel_footprint
from .weingarten import weingarten_fit

__all__ = ["PanelCheck", "check_panel"]


@dataclass(frozen=True)
class PanelCheck:
    """What :func:`check_panel` finds (lengths in mm, curvatures in 1/m^2 and 1/m).

    Attributes:
        name: the panel's name.
        K_min, K_max, H_min, H_max: curvature ranges; mixed_sign: K takes both signs.
        footprint_mm: (x, z) extent of the panel in its frame.
        weingarten_rms_mm, weingarten_max_mm: panel to the fitted Weingarten surface (the start's
            predicted error); relation_rms: the relation's residual over |p|.
        lam, mu: the fitted relation's coefficients (m^2, m per unit |p|).
        h0_mm: the boards' start height (Eq. 7 clipped to ``max_h0``); h0_eq7_mm before clipping.
        supports_extent_mm: (x, z) half extent of the initial supports' centerlines.
        problems: why the machine cannot start this design (empty: it can).
    """

    name: str
    K_min: float
    K_max: float
    H_min: float
    H_max: float
    mixed_sign: bool
    footprint_mm: tuple
    weingarten_rms_mm: float
    weingarten_max_mm: float
    relation_rms: float
    lam: float
    mu: float
    h0_mm: float
    h0_eq7_mm: float
    supports_extent_mm: tuple
    problems: tuple

    @property
    def fits(self) -> bool:
        """Whether the machine can start this design."""
        return not self.problems

    def as_dict(self) -> dict:
        return {**asdict(self), "fits": self.fits}


def check_panel(panel, scene: MachineScene, options: DesignOptions | None = None) -> PanelCheck:
    """The quick report of module docstring for ``panel`` on the machine ``scene``."""
    opts = options or DesignOptions()
    curv = measure(panel.surface)
    problems, fit, init, h0_eq7 = [], None, None, float("nan")
    try:  # too small or too large, no Weingarten fit (a dome, a flat panel), or the initial boards cross
        check_panel_size(panel, scene)
        fit = weingarten_fit(panel, opts.weingarten)
        _, init, fit, h0_eq7 = initial_design(panel, scene, opts, fit=fit)
    except ValueError as err:
        problems.append(str(err).splitlines()[0])
    footprint = tuple(v * 1e3 for v in panel_footprint(panel))
    extent = (float("nan"), float("nan"))
    h0 = float("nan") if init is None else float(init.h0)
    if init is not None:
        P = np.concatenate(init.curves)
        extent = tuple(float(v) * 1e3 for v in np.max(np.abs(P[:, [0, 2]]), axis=0))
        lo, hi = opts.h0_range
        if not lo <= h0 <= hi:
            problems.append(f"h0 = {h0 * 1e3:.0f} mm lies outside h0_range ({lo * 1e3:.0f}, {hi * 1e3:.0f}) mm")
    return PanelCheck(
        name=getattr(panel, "name", "panel"), K_min=curv["K_min"], K_max=curv["K_max"], H_min=curv["H_min"],
        H_max=curv["H_max"], mixed_sign=bool(curv["mixed_sign"]), footprint_mm=footprint,
        **_fit_record(fit),
        h0_mm=h0 * 1e3, h0_eq7_mm=float(h0_eq7) * 1e3, supports_extent_mm=extent, problems=tuple(problems))


def _fit_record(fit) -> dict:
    """The Weingarten fit's entries of :class:`PanelCheck` (NaN without a fit)."""
    if fit is None:
        return dict.fromkeys(("weingarten_rms_mm", "weingarten_max_mm", "relation_rms", "lam", "mu"), float("nan"))
    return dict(weingarten_rms_mm=float(fit.rms_distance) * 1e3, weingarten_max_mm=float(fit.max_distance) * 1e3,
                relation_rms=float(fit.rms_relation), lam=float(fit.lam), mu=float(fit.mu))
