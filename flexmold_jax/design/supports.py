"""Initial support curves from a Weingarten fit (paper Sec. 4.2, Fig. 7, 9, Eq. 7).

In the panel frame (y up), four vertical section planes sit ``plane_offset``
outside the panel's bounding box: x = x_max + o, z = z_max + o, x = x_min - o,
z = z_min - o. Each support centerline is the directrix of the fillet pipe of
radius R = r + h/2 (bullnose radius plus half the membrane thickness) that
touches the Weingarten surface S from below (its -normal side) and the section
plane from the side away from the panel (Fig. 7): the centres

    c(u, v) = S(u, v) - R n(u, v)   with   c . e_plane = plane + R * (outward sign).

Each curve is sampled uniformly in its horizontal coordinate between the
centerline planes of its two neighbours, so the four curves form a closed loop
(curve i ends where curve i + 1 starts, at a corner of the loop); the foot
points are found by Newton's method on (u, v) from a dense-grid start.

Placement (Sec. 4.2): the curve set is rotated about its centroid (arc-length
weighted) by small angles about x and z, R = R_z(theta_z) R_x(theta_x), to
minimise the height (y extent) of its bounding box, then translated so that
the centroid sits at (0, h0, 0) in machine coordinates (clamp plane y = 0,
membrane centred at the origin). The same rigid motion (R, t), x -> R x + t, is
the initial panel pose.

Eq. 7: h0 = rho - sqrt(rho^2 - (d/2)^2) with rho = lam / mu and d the smaller
membrane dimension, evaluated as (d/2)^2 / (rho + sqrt(rho^2 - (d/2)^2)) (no
cancellation; mu = 0 gives rho = inf and h0 = 0, the flat limit). Where
rho < d/2 no sphere of radius rho spans the membrane; h0 is then d/2, the
hemisphere, which is where Eq. 7 ends at rho = d/2 (h0 is continuous in rho).
"""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from ..geometry.bspline import BSplineSurface
from .weingarten import WeingartenFit

__all__ = ["InitialSupports", "initial_supports", "initial_height", "arc_centroid"]

_GRID = 129  # start grid for the foot-point Newton iterations


@dataclasses.dataclass(frozen=True)
class InitialSupports:
    """Result of `initial_supports`.

    Attributes:
      curves: four (samples, 3) centerline polylines in machine coordinates, m,
        in loop order (+x, +z, -x, -z side of the panel); curve i ends where
        curve i + 1 starts.
      h0: height of the curves' centroid above the clamp plane (Eq. 7), m.
      R: (3, 3) rotation and t: (3,) translation, m: x_machine = R x_panel + t
        (the initial panel pose and the motion of the curves).
      rotation_angles: (theta_x, theta_z), rad; R = R_z(theta_z) R_x(theta_x).
      bbox_height_before, bbox_height_after: y extent of the curves before and
        after the rotation, m.
      rho: sphere radius lam / mu used in Eq. 7, m (inf when mu = 0).
      planes: four (axis, value, outward sign) section planes in the panel frame
        (axis 0: x, 2: z; value in m), in the order of ``curves``.
      contact_radius: R = r + h/2 used, m.
    """

    curves: list
    h0: float
    R: np.ndarray
    t: np.ndarray
    rotation_angles: tuple[float, float]
    bbox_height_before: float
    bbox_height_after: float
    rho: float
    planes: tuple
    contact_radius: float


def initial_height(lam: float, mu: float, d: float) -> tuple[float, float]:
    """Eq. 7: (h0, rho) for stress coefficients lam, mu (same |p| units) and span d (m).

    See the module docstring for mu = 0 (h0 = 0) and rho < d/2, lam = 0 included (h0 = d/2).
    """
    if not (lam >= 0 and mu >= 0 and lam + mu > 0 and d > 0):
        raise ValueError(f"expected lam >= 0, mu >= 0 (not both 0), d > 0, found lam={lam}, mu={mu}, d={d}")
    rho = np.inf if mu == 0 else lam / mu
    half = 0.5 * d
    if rho <= half:
        return half, float(rho)
    return float(half * half / (rho + np.sqrt(rho * rho - half * half))), float(rho)


def _rotation(theta_x: float, theta_z: float) -> np.ndarray:
    cx, sx, cz, sz = np.cos(theta_x), np.sin(theta_x), np.cos(theta_z), np.sin(theta_z)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Rx


def _centres(surface, radius, uv):
    """Sphere centres c = S - R n (m, 3) and dc/d(u, v) (m, 3, 2) at parameters uv (m, 2)."""
    d = surface.derivatives(uv[:, 0], uv[:, 1], 2)
    N = jnp.cross(d[(1, 0)], d[(0, 1)])
    Nu = jnp.cross(d[(2, 0)], d[(0, 1)]) + jnp.cross(d[(1, 0)], d[(1, 1)])
    Nv = jnp.cross(d[(1, 1)], d[(0, 1)]) + jnp.cross(d[(1, 0)], d[(0, 2)])
    norm = jnp.linalg.norm(N, axis=-1, keepdims=True)
    n = N / norm

    def dn(Nx):  # derivative of N / |N|
        return (Nx - n * jnp.sum(n * Nx, -1, keepdims=True)) / norm

    J = jnp.stack([d[(1, 0)] - radius * dn(Nu), d[(0, 1)] - radius * dn(Nv)], -1)
    return d[(0, 0)] - radius * n, J


@partial(jax.jit, static_argnames="iterations")
def _foot_points(surface, radius, uv, E, target, iterations=25):
    """Newton on (u, v): E @ (S - R n)(u, v) = target, per point. uv (m, 2), E (m, 2, 3), target (m, 2)."""

    def step(_, uv):
        c, J = _centres(surface, radius, uv)
        F = jnp.einsum("mij,mj->mi", E, c) - target
        A = jnp.einsum("mij,mjk->mik", E, J)  # (m, 2, 2)
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
        du = (A[:, 1, 1] * F[:, 0] - A[:, 0, 1] * F[:, 1]) / det
        dv = (A[:, 0, 0] * F[:, 1] - A[:, 1, 0] * F[:, 0]) / det
        return uv - jnp.stack([du, dv], 1)

    uv = jax.lax.fori_loop(0, iterations, step, uv)
    c = _centres(surface, radius, uv)[0]
    return uv, c, jnp.einsum("mij,mj->mi", E, c) - target


def _panel_box(surface: BSplineSurface) -> np.ndarray:
    """(x_min, x_max, z_min, z_max) of the panel boundary, m."""
    s, o = np.linspace(0, 1, 201), np.zeros(201)
    P = np.asarray(surface(np.r_[s, s, o, o + 1], np.r_[o, o + 1, s, s]))
    return np.array([P[:, 0].min(), P[:, 0].max(), P[:, 2].min(), P[:, 2].max()])


def _centerlines(surface, box, offset, radius, samples):
    """Four (samples, 3) centerlines in the panel frame and their section planes."""
    xlo, xhi, zlo, zhi = box[0] - offset, box[1] + offset, box[2] - offset, box[3] + offset
    planes = ((0, xhi, 1.0), (2, zhi, 1.0), (0, xlo, -1.0), (2, zlo, -1.0))
    c = {0: (xlo - radius, xhi + radius), 2: (zlo - radius, zhi + radius)}  # neighbouring centre planes
    U, V = surface.grid(_GRID)  # start: nearest node of a dense grid of sphere centres
    d = {k: np.asarray(a).reshape(-1, 3) for k, a in surface.derivatives(U, V, 1).items()}
    n = np.cross(d[(1, 0)], d[(0, 1)])
    grid = d[(0, 0)] - radius * n / np.linalg.norm(n, axis=1, keepdims=True)
    E, target, near = [], [], []
    for axis, value, sign in planes:
        other = 2 - axis
        lo, hi = c[other]
        run = np.linspace(lo, hi, samples) if (axis == 0) == (sign > 0) else np.linspace(hi, lo, samples)
        tgt = np.stack([np.full(samples, value + sign * radius), run], 1)
        E.append(np.broadcast_to(np.eye(3)[[axis, other]], (samples, 2, 3)))
        target.append(tgt)
        near.append(np.argmin(((grid[:, [axis, other]][None] - tgt[:, None]) ** 2).sum(-1), axis=1))
    E, target, near = np.concatenate(E), np.concatenate(target), np.concatenate(near)
    uv0 = np.stack([U.ravel()[near], V.ravel()[near]], 1)
    uv, centres, F = (np.asarray(a) for a in _foot_points(surface, radius, jnp.asarray(uv0), jnp.asarray(E), jnp.asarray(target)))
    if not np.all(np.abs(F) < 1e-10):
        raise ValueError(f"support curves: foot-point iteration did not converge (max residual {np.abs(F).max():.3g} m)")
    if np.any(uv < -1e-9) or np.any(uv > 1 + 1e-9):
        raise ValueError("support curves: the Weingarten surface does not reach the section planes; "
                         f"expected foot points in [0, 1]^2, found u, v in [{uv.min():.3g}, {uv.max():.3g}]. "
                         "Increase WeingartenOptions.extension (or margin).")
    return np.split(centres, 4), planes


def arc_centroid(curves) -> np.ndarray:
    """Arc-length weighted centroid of polylines (3,)."""
    mids, lengths = [], []
    for c in curves:
        mids.append(0.5 * (c[1:] + c[:-1]))
        lengths.append(np.linalg.norm(np.diff(c, axis=0), axis=1))
    mids, lengths = np.concatenate(mids), np.concatenate(lengths)
    return (lengths[:, None] * mids).sum(0) / lengths.sum()


def _height(P: np.ndarray) -> float:
    return float(np.ptp(P[:, 1]))


def _level(points: np.ndarray, centroid: np.ndarray):
    """(theta_x, theta_z) minimising the bounding-box height of points rotated about centroid."""
    q = points - centroid

    def height(theta):
        return _height(q @ _rotation(*theta).T)

    res = minimize(height, np.zeros(2), method="Nelder-Mead",
                   options=dict(initial_simplex=[[0, 0], [0.05, 0], [0, 0.05]], xatol=1e-10, fatol=1e-13))
    return (float(res.x[0]), float(res.x[1])) if res.fun <= height(np.zeros(2)) else (0.0, 0.0)


def initial_supports(fit: WeingartenFit, panel, *, membrane_size=(0.66, 0.88), contact_radius=0.0065,
                     plane_offset=0.02, samples: int = 64) -> InitialSupports:
    """Initial support centerlines, height h0 and panel pose from a Weingarten fit.

    Args:
      fit: `WeingartenFit` of the panel (its surface must reach the section planes).
      panel: the `Panel` (or its `BSplineSurface`) the fit was made for, panel frame.
      membrane_size: (x, z) extent of the clamped membrane, m.
      contact_radius: R = r + h/2, m (5 mm bullnose + 1.5 mm half thickness).
      plane_offset: distance of the section planes outside the panel boundary, m.
      samples: points per curve (>= 2).
    Returns:
      `InitialSupports` (machine coordinates; see the module docstring).
    Raises:
      ValueError: bad input, or curves (with the contact radius) outside the membrane footprint.
    """
    if not isinstance(fit, WeingartenFit):
        raise ValueError(f"fit: expected a WeingartenFit, found {type(fit).__name__}")
    surface = getattr(panel, "surface", panel)
    if not isinstance(surface, BSplineSurface):
        raise ValueError(f"panel: expected a Panel or BSplineSurface, found {type(panel).__name__}")
    size = np.asarray(membrane_size, dtype=float)
    if size.shape != (2,) or not np.all(size > 0):
        raise ValueError(f"membrane_size: expected two positive lengths (x, z) in m, found {membrane_size}")
    if not (contact_radius > 0 and plane_offset >= 0 and int(samples) >= 2):
        raise ValueError(f"expected contact_radius > 0, plane_offset >= 0, samples >= 2, found "
                         f"{contact_radius}, {plane_offset}, {samples}")
    local, planes = _centerlines(fit.surface, _panel_box(surface), float(plane_offset), float(contact_radius), int(samples))
    points = np.concatenate(local)
    centroid = arc_centroid(local)
    angles = _level(points, centroid)
    R = _rotation(*angles)
    h0, rho = initial_height(fit.lam, fit.mu, float(size.min()))
    t = np.array([0.0, h0, 0.0]) - R @ centroid
    curves = [c @ R.T + t for c in local]
    moved = np.concatenate(curves)
    reach = np.abs(moved[:, [0, 2]]).max(axis=0) + contact_radius
    if np.any(reach > 0.5 * size):
        raise ValueError(f"support curves do not fit the membrane footprint: expected |x|, |z| + R <= "
                         f"{0.5 * size[0]:.4g}, {0.5 * size[1]:.4g} m, found {reach[0]:.4g}, {reach[1]:.4g} m")
    return InitialSupports(curves, h0, R, t, angles, _height(points), _height(moved), rho, planes, float(contact_radius))
