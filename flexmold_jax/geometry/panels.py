"""Panel library: test panels TP1..TP4 and the 3 x 3 facade P1..P9.

Every panel is a 205 x 205 mm height field ``y = f(x, z)`` (metres, y up)
centred at the origin, given by a polynomial of degree <= 4 in each variable
and represented *exactly* as a degree-(4, 4) B-spline with 8 x 8 control points
(the paper's Weingarten-fit setup). Parameterisation: ``x`` grows with u, ``z``
decreases with v, so the normal ``S_u x S_v`` points up (+y); with this normal
a sagging (deflated-membrane-like) bowl has H > 0.

The polynomial coefficients were tuned offline (least squares on the min/max
of K over the measuring grid, with hinge penalties keeping H > 0 on
TP1..TP3 and all facade panels, a mean-curvature side change on TP4, and on
the facade: 7 mixed-sign panels, P8 single-signed with the smallest Gauss
image) and are hard-coded here; building a panel is one small linear solve.

Facade layout (as in the paper, Fig. 1): the design surface spans
615 x 615 mm; seen from above (+y) with x to the right, the facade's top is
-z. Panels are numbered column by column, P1..P3 the left column top to
bottom, P4..P6 the middle one (P5 the centre), P7..P9 the right one.
``panel.offset`` is the translation that puts a facade panel back in place.

`summary` measures, per panel, K and H on a 65 x 65 uniform parameter grid
(boundary included) and the Gauss-image area as the total absolute
curvature ``int |K| dA`` (steradian; the area of the Gauss image counted with
multiplicity, equal to ``|int K dA|`` where K has one sign), by Gauss-Legendre
quadrature.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache, partial
from math import comb

import jax
import numpy as np

from .bspline import BSplineSurface, clamped_knots, span_quadrature
from .curvature import mean_gaussian
from .fitting import lsq_surface

__all__ = [
    "Panel", "HALF_WIDTH", "PAPER_K_RANGES", "PAPER_P8_GAUSS_AREA",
    "names", "get", "summary", "measure", "facade_surface", "facade_window", "height_field_surface",
]

HALF_WIDTH = 0.1025  # m, half the 205 mm panel width

#: Gaussian-curvature ranges (1/m^2) reported in the paper (Sec. 6.1, 6.2).
PAPER_K_RANGES = {
    "TP1": (2.72, 4.89),
    "TP2": (4.33, 20.71),
    "TP3": (-12.12, -0.80),
    "TP4": (-3.78, 3.76),
    "facade": (-4.41, 3.49),
}
#: Gauss-image area of the near-developable facade panel P8 (sr), paper Sec. 6.2.
PAPER_P8_GAUSS_AREA = 0.021

# y = sum c[i, j] (x / HALF_WIDTH)^i (z / HALF_WIDTH)^j, coefficients in metres
_TEST_PANELS = {
    "TP1": (
        "K > 0, close to a deflated membrane",
        {(2, 0): 11.091273e-3, (0, 2): 10.6423694e-3, (4, 0): 0.154137015e-3, (0, 4): -0.369681194e-3,
         (2, 2): 0.157929941e-3, (3, 0): 0.515742567e-3, (1, 2): 0.30343213e-3, (2, 1): 0.0844644441e-3},
    ),
    "TP2": (
        "K >> 0, strongly curved bowl",
        {(2, 0): 24.8537737e-3, (0, 2): 22.9283571e-3, (4, 0): -1.30340987e-3, (0, 4): -1.31491564e-3,
         (2, 2): 0.143825963e-3, (3, 0): 0.828820117e-3, (0, 3): 0.179537237e-3, (1, 1): 0.932411897e-3},
    ),
    "TP3": (
        "K < 0, saddle with H > 0",
        {(2, 0): 16.3338508e-3, (3, 0): 3.46489509e-3, (0, 2): -7.8884687e-3, (1, 2): -5.21743824e-3,
         (4, 0): 0.549116657e-3, (0, 4): -0.460479531e-3, (1, 1): 0.0411989726e-3},
    ),
    "TP4": (
        "K < 0 and K > 0, side change of the mean-curvature normal",
        {(3, 0): 5.41477142e-3, (0, 2): 6.73605733e-3, (2, 0): 0.464311759e-3, (1, 2): -0.172668968e-3},
    ),
}

# facade design surface: y = sum c[i, j] (x / (3 HALF_WIDTH))^i (z / (3 HALF_WIDTH))^j, metres
_FACADE = {
    (2, 0): 50.12518906e-3, (1, 1): 29.89887329e-3, (0, 2): 64.00136678e-3,
    (3, 0): -2.608186081e-3, (2, 1): 88.87361047e-3, (1, 2): -5.71495763e-3, (0, 3): -28.92549179e-3,
    (4, 0): 19.95297722e-3, (3, 1): -11.30361564e-3, (2, 2): 1.419763393e-3, (1, 3): 18.19802606e-3,
    (0, 4): -3.402787189e-3,
}
_FACADE_DESCRIPTIONS = {f"P{k}": "facade panel, K < 0 and K > 0" for k in range(1, 10)}
_FACADE_DESCRIPTIONS.update(P5="facade centre panel, K > 0", P8="facade panel, almost developable (K >= 0, smallest Gauss image)")


@partial(jax.tree_util.register_dataclass, data_fields=["surface"], meta_fields=["name", "description", "offset", "fit_rms", "fit_max"])
@dataclasses.dataclass(frozen=True)
class Panel:
    """A target panel.

    Attributes:
      name: e.g. "TP1" or "P5".
      surface: `BSplineSurface` covering exactly the panel (metres, y up).
      description: short text.
      offset: (3,) translation (m) from panel to facade coordinates (zeros for test panels).
      fit_rms, fit_max: closest-point fit errors (m) when fitted to a mesh, else None.
    """

    name: str
    surface: BSplineSurface
    description: str = ""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fit_rms: float | None = None
    fit_max: float | None = None


def height_field_surface(coeffs: dict, scale: float, x_range, z_range, n_ctrl=(8, 8), degree=(4, 4)) -> BSplineSurface:
    """B-spline of ``y = sum c[i, j] (x/scale)^i (z/scale)^j`` over ``x_range x z_range`` (m).

    Exact (to rounding) when the polynomial degree in each variable is at most
    the spline degree. u maps to x (increasing), v to z (decreasing): normal +y.
    """
    if any(i > degree[0] or j > degree[1] for i, j in coeffs):
        raise ValueError(f"polynomial degree per variable must be <= spline degree {degree}, found terms {sorted(coeffs)}")
    knots = tuple(clamped_knots(n_ctrl[i], degree[i]) for i in range(2))
    g = [np.linspace(0, 1, 3 * n) for n in n_ctrl]
    U, V = (a.ravel() for a in np.meshgrid(*g, indexing="ij"))
    x = x_range[0] + U * (x_range[1] - x_range[0])
    z = z_range[1] - V * (z_range[1] - z_range[0])
    y = sum(c * (x / scale) ** i * (z / scale) ** j for (i, j), c in coeffs.items())
    return lsq_surface(np.stack([x, y, z], 1), np.stack([U, V], 1), knots, degree)


def _facade_cell(name):
    k = int(name[1:]) - 1
    col, row = divmod(k, 3)
    return (2 * col - 2) * HALF_WIDTH, (2 * row - 2) * HALF_WIDTH  # cell centre (x0, z0)


def _shifted(coeffs, scale, x0, z0):
    """Coefficients of f(x + x0, z + z0) - f(x0, z0) in the same scaled monomials."""
    P = np.zeros((5, 5))
    for (i, j), c in coeffs.items():
        P[i, j] = c
    X0, Z0 = x0 / scale, z0 / scale
    out = np.zeros((5, 5))
    for i in range(5):
        for j in range(5):
            for a in range(i + 1):
                for b in range(j + 1):
                    out[a, b] += P[i, j] * comb(i, a) * comb(j, b) * X0 ** (i - a) * Z0 ** (j - b)
    f0 = out[0, 0]
    out[0, 0] = 0.0
    return {(a, b): out[a, b] for a in range(5) for b in range(5) if out[a, b] != 0.0}, f0


def names() -> list[str]:
    """Panel names: "TP1".."TP4", "P1".."P9"."""
    return list(_TEST_PANELS) + [f"P{k}" for k in range(1, 10)]


def facade_surface() -> BSplineSurface:
    """The facade design surface over [-307.5, 307.5]^2 mm in x-z (normal +y)."""
    s = 3 * HALF_WIDTH
    return height_field_surface(_FACADE, s, (-s, s), (-s, s))


@lru_cache(maxsize=None)
def get(name: str) -> Panel:
    """The library panel ``name`` (see `names`)."""
    h = HALF_WIDTH
    if name in _TEST_PANELS:
        desc, coeffs = _TEST_PANELS[name]
        return Panel(name, height_field_surface(coeffs, h, (-h, h), (-h, h)), desc)
    if name not in names():
        raise ValueError(f"unknown panel {name!r}, expected one of {names()}")
    return facade_window(*_facade_cell(name), name=name, description=_FACADE_DESCRIPTIONS[name])


def facade_window(x0: float, z0: float, half=(HALF_WIDTH, HALF_WIDTH), name: str | None = None,
                  description: str = "") -> Panel:
    """The panel of the facade design surface over |x - x0| <= half[0], |z - z0| <= half[1] (m, facade
    coordinates; default 205 x 205 mm), with the ``offset`` that puts it back; P1..P9 are the windows
    of the 3 x 3 grid. Other windows are other splits of the facade (e.g. to see where a region would
    fit the machine better)."""
    coeffs, y0 = _shifted(_FACADE, 3 * HALF_WIDTH, x0, z0)
    hx, hz = map(float, half)
    surface = height_field_surface(coeffs, 3 * HALF_WIDTH, (-hx, hx), (-hz, hz))
    label = name or f"window({x0 * 1e3:+.0f}, {z0 * 1e3:+.0f}) mm, {2e3 * hx:.0f} x {2e3 * hz:.0f} mm"
    return Panel(label, surface, description, offset=(float(x0), float(y0), float(z0)))


def measure(surface: BSplineSurface, n_grid: int = 65, n_gauss: int = 24) -> dict:
    """Curvature statistics of a surface (see module docstring for the measuring rule).

    NumPy throughout (:meth:`BSplineSurface.grid_derivatives`), so a report compiles nothing.
    """
    (qu, wu), (qv, wv) = (span_quadrature(k, n_gauss) for k in surface.knots)
    g = np.linspace(0.0, 1.0, n_grid)
    H, K = mean_gaussian(surface.grid_derivatives(g, g, 2))
    d = surface.grid_derivatives(qu, qv, 2)
    Kq = mean_gaussian(d)[1]
    dA = np.linalg.norm(np.cross(d[(1, 0)], d[(0, 1)]), axis=-1) * np.outer(wu, wv)
    out = dict(H_min=float(H.min()), H_max=float(H.max()), K_min=float(K.min()), K_max=float(K.max()),
               gauss_image_area=float(np.sum(np.abs(Kq) * dA)), integral_K=float(np.sum(Kq * dA)),
               area=float(np.sum(dA)))
    out["mixed_sign"] = out["K_min"] < 0.0 < out["K_max"]
    return out


def summary(panel_names=None) -> list[dict]:
    """Per-panel table: name, K_min, K_max (1/m^2), H_min, H_max (1/m),
    gauss_image_area = int |K| dA (sr), integral_K (sr), area (m^2), mixed_sign."""
    return [{"name": n, **measure(get(n).surface)} for n in (panel_names or names())]
