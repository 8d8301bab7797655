"""Local step of the local-global loop (paper Sec. 5.4.1): point-to-plane ICP of the panel pose.

The target points ``y_i`` (panel frame, m) are posed as ``R y_i + t`` (machine
frame, m) and registered to the static membrane mesh by minimising the
point-to-plane objective (Chen and Medioni 1992; paper Eq. 13)

    D(R, t) = sum_i w_i ((R y_i + t - x_i) . n_i)^2,          m^2 for sum w_i = 1,

where ``x_i`` is the closest membrane point to ``R y_i + t`` and ``n_i`` the unit
normal of its face. Each iteration recomputes the correspondences
(:class:`flexmold_jax.design.objective.MembraneIndex`), solves the linearised
(small-angle Gauss-Newton) least squares for the pose increment, and accepts the
step only if D does not increase (halving it otherwise).

Degrees of freedom (``dofs``):

* ``"full"``: all 6, ``R <- exp([w]) R``, ``t <- t + dt``.
* ``"paper"``: the 3 of Sec. 5.4.1 (y is up here): tilts about the horizontal x
  and z axes and a vertical translation; ``t_x, t_z`` stay at ``t0``'s values.
  The pose set is ``R = exp([w]) R0`` with ``w = (w_x, 0, w_z)`` (a rotation about
  a horizontal axis through the panel-frame origin, composed after ``R0``) and
  ``t = t0 + (0, t_y, 0)``. Keeping ``w``'s y component at zero (rather than
  composing many small x/z rotations, whose commutators would let a rotation
  about y creep in) makes this a true 3-parameter family, so Gauss-Newton uses
  the exact Jacobian through the left Jacobian of ``exp``.

In both modes ``R`` is projected to SO(3) (polar decomposition) after every
update, the "projected" step of the paper. Host-side numpy; not differentiable.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .objective import MembraneIndex

__all__ = ["IcpResult", "icp_pose", "project_to_rotation", "rotation_exp"]


@dataclass(frozen=True)
class IcpResult:
    """ICP outcome: pose ``R`` (3, 3) and ``t`` (3,) m, final ``D`` (m^2 x weight unit),
    ``iterations`` (accepted Gauss-Newton steps), ``history`` (D before the first and
    after every accepted step; non-increasing)."""

    R: np.ndarray
    t: np.ndarray
    D: float
    iterations: int
    history: list[float]


def _hat(w):
    """Cross-product matrix [w] (3, 3) of a (3,) vector."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_exp(w) -> np.ndarray:
    """Rotation matrix exp([w]) (3, 3) of a rotation vector w (3,), rad (scipy's ``Rotation.from_rotvec``)."""
    return Rotation.from_rotvec(np.asarray(w, dtype=np.float64)).as_matrix()


def _left_jacobian(w) -> np.ndarray:
    """Left Jacobian (3, 3) of SO(3) at w: d exp([w]) = [J dw] exp([w])."""
    th, K = np.linalg.norm(w), _hat(w)
    if th < 1e-8:
        return np.eye(3) + 0.5 * K + K @ K / 6
    return np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * K @ K


def project_to_rotation(M) -> np.ndarray:
    """Closest rotation (3, 3) to a (3, 3) matrix in the Frobenius norm (SVD polar, det fixed to +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ S @ Vt


def _residuals(index: MembraneIndex, points, R, t):
    """Point-to-plane residuals r (k,), m, unit normals n (k, 3) and posed points R y (k, 3)."""
    x, F = index.x, index.F
    Ry = points @ R.T
    p = Ry + t
    corr = index.closest(p)
    face, bary = np.asarray(corr.face), np.asarray(corr.bary)
    tri = x[F[face]]
    xc = np.einsum("ij,ijk->ik", bary, tri)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", p - xc, n), n, Ry


def _check(x, F, points, R0, t0, weights, dofs, iterations):
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3) if np.size(x) % 3 == 0 else None
    if x is None or not np.all(np.isfinite(x)):
        raise ValueError("x must be finite membrane positions of shape (n, 3)")
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] == 0 or F.min() < 0 or F.max() >= x.shape[0]:
        raise ValueError(f"F must be (m, 3) vertex indices into x, found shape {F.shape}")
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] == 0 or not np.all(np.isfinite(P)):
        raise ValueError(f"points must be finite with shape (k, 3), found {P.shape}")
    R0, t0 = np.asarray(R0, dtype=np.float64), np.asarray(t0, dtype=np.float64)
    if R0.shape != (3, 3) or t0.shape != (3,) or not (np.all(np.isfinite(R0)) and np.all(np.isfinite(t0))):
        raise ValueError(f"R0 must be a finite (3, 3) rotation and t0 a finite (3,), found {R0.shape}, {t0.shape}")
    if not np.allclose(R0.T @ R0, np.eye(3), atol=1e-6) or np.linalg.det(R0) <= 0:
        raise ValueError("R0 must be a rotation (orthogonal, det +1)")
    w = np.full(P.shape[0], 1.0 / P.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (P.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError(f"weights must be finite, non-negative, not all zero, shape ({P.shape[0]},)")
    if dofs not in ("paper", "full"):
        raise ValueError(f"dofs must be 'paper' or 'full', found {dofs!r}")
    if int(iterations) < 0:
        raise ValueError(f"iterations must be >= 0, found {iterations}")
    return x, F.astype(np.int64), P, R0, t0, w


def icp_pose(x, F, points, R0, t0, weights=None, *, iterations: int = 50, tol: float = 1e-12,
             dofs: str = "paper", halvings: int = 8) -> IcpResult:
    """Point-to-plane ICP of target points onto a static membrane mesh (paper Sec. 5.4.1).

    Args:
        x: (n, 3) membrane positions, m (machine frame).
        F: (m, 3) membrane faces.
        points: (k, 3) target points y_i in the panel frame, m.
        R0, t0: initial pose, (3, 3) rotation and (3,) translation, m.
        weights: (k,) w_i, e.g. vertex areas (default 1/k each).
        iterations: maximum number of Gauss-Newton steps.
        tol: stop when D's relative decrease ``(D_old - D_new) / D_old`` falls below it,
            or when the step is below ``tol`` (rad and m alike).
        dofs: ``"paper"`` (tilts about x and z, translation along y) or ``"full"`` (6 DOF).
        halvings: how often a step that increases D is halved before giving up.

    Returns:
        :class:`IcpResult` with the pose, D (weighted sum of squared residuals, m^2
        times the weights' unit) and the history of D.

    Raises:
        ValueError: non-finite or mis-shaped inputs, a non-rotation R0, unknown dofs.
    """
    x, F, P, R0, t0, w = _check(x, F, points, R0, t0, weights, dofs, iterations)
    paper = dofs == "paper"
    omega = np.zeros(3)  # paper mode: R = exp([omega]) R0, omega[1] = 0
    R, t = project_to_rotation(R0), t0.copy()
    index = MembraneIndex(x, F)  # the membrane is static: one k-d tree for every pose tried
    r, n, Ry = _residuals(index, P, R, t)
    D = float(w @ r**2)
    history, accepted = [D], 0
    sw = np.sqrt(w)
    for _ in range(int(iterations)):
        if D == 0.0:
            break
        # d r_i = (J dw) x (R y_i) . n_i + n_i . dt = dw . J^T (R y_i x n_i) + n_i . dt
        J_rot = np.cross(Ry, n) @ (_left_jacobian(omega) if paper else np.eye(3))
        A = np.hstack([J_rot[:, [0, 2]], n[:, [1]]]) if paper else np.hstack([J_rot, n])
        step = np.linalg.lstsq(sw[:, None] * A, -sw * r, rcond=None)[0]
        for _h in range(halvings + 1):
            if paper:
                om = omega + np.array([step[0], 0.0, step[1]])
                R_new = project_to_rotation(rotation_exp(om) @ R0)
                t_new = t0 + np.array([0.0, t[1] - t0[1] + step[2], 0.0])
            else:
                R_new = project_to_rotation(rotation_exp(step[:3]) @ R)
                t_new = t + step[3:]
            r_new, n_new, Ry_new = _residuals(index, P, R_new, t_new)
            D_new = float(w @ r_new**2)
            if D_new <= D:
                break
            step = 0.5 * step
        else:
            break  # no descent along the Gauss-Newton direction: converged to round-off
        decrease = (D - D_new) / D
        if paper:
            omega = om
        R, t, r, n, Ry, D = R_new, t_new, r_new, n_new, Ry_new, D_new
        history.append(D)
        accepted += 1
        if decrease < tol or np.linalg.norm(step) < tol:
            break
    return IcpResult(R, t, D, accepted, history)
