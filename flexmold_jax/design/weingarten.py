"""Quadratic Weingarten surface fit of an extended panel (paper Sec. 4.2, 5.2, Eq. 5-6).

The target panel is extended beyond its boundary (`extend_surface`), and a
B-spline surface S (degree 4, 8 x 8 control points by default) together with
(lambda, mu, p) minimises, in scaled coordinates X' = (X - centre) / L,

    E = 1/2 [ w_W sum_i r_i^2                                    (relation, all samples)
            + w_c sum_j |S(u_j, v_j) - T_j|^2 / L^2              (closeness, panel region)
            + w_f sum_d (C - C0)_d^T R (C - C0)_d ]             (fairness, thin plate)

with the Weingarten residual of Eq. 6 divided by |p|,

    r = lambda (k1|k1| + k2|k2|) + mu (k1 + k2) + p,     lambda > 0, mu >= 0, p < 0.

Conventions and choices
-----------------------
* Normal n = S_u x S_v / |.| points to the open side of the membrane; with p < 0
  the relation needs H > 0 (curvature positive where the surface bends towards n).
  A panel with its normal down, a flat one, or one with H <= 0 everywhere is refused
  before anything is set up or compiled (`shape_problem`, NumPy, milliseconds).
* Scale: Eq. 6 is unchanged when (lambda, mu, p) scale together, so p = -1 is
  fixed; ``lam`` (m^2) and ``mu`` (m) are reported in units of |p|, and r is the
  residual relative to |p|. lambda = s_1 exp(A tanh(a / A)), mu = s_2 exp(A tanh(b / A))
  with A = 30 and s_i = 1 / RMS of the term's curvature factor on the start
  surface: smooth, strictly positive, and a binding bound saturates (share
  >= e^-30) instead of running off to infinity or underflowing.
  A bound whose term carries less than ``bound_tol`` of the balance
  |lambda kk| + |mu 2H| + |p| (RMS over the samples) is reported active:
  "lam" (a constant-mean-curvature fit), "mu" (pure quadratic law) or "p"
  (p -> 0 relative to the stresses: a near-minimal surface).
* k1|k1| + k2|k2| by `k_abs_k` (closed form in H, K, smooth at umbilics).
* Start C0: the target continued by its end polynomial pieces (`extend_surface`)
  and refitted to the Weingarten basis. The thin-plate fairness acts on the
  change C - C0 (``fairness_reference="start"``), so it regularises the
  extension without flattening the surface (a sphere stays a sphere);
  ``"zero"`` gives the classic fairness of C itself.
* Closeness pairs target point T(s, t) with S at the panel box parameters
  (u0 + s (u1 - u0), v0 + t (v1 - v0)) of the extended domain: linear in the
  control points, so closeness and fairness add a constant block to J^T J.
* Solver: Levenberg-Marquardt in `lax.while_loop` on structured normal
  equations (relation rows by the chain rule through basis matrices, constant
  linear block), Nielsen damping with rotation-invariant Marquardt scaling (one
  scale per control point), stop on relative cost decrease < ``ftol``.
* Formulation "aux": the paper's auxiliary unknowns kbar_i = k_i|k_i| per sample
  with the constraints of Sec. 5.2 (sqrt(H*^2 - K*) and sign(kbar_i*) frozen at
  the previous iterate), eliminated per sample by a Schur complement.
* Relations: "quadratic" (Eq. 6), "linear" (2 lambda K + mu H + p = 0, Rogers
  and Schief; same sign constraints), "none" (the plain B-spline extension of
  the target, refitted to the Weingarten basis; lambda, mu then come from a
  non-negative least-squares fit of Eq. 6 on that surface, for comparison and h0).
"""
from __future__ import annotations

import dataclasses
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import nnls

from ..geometry.bspline import BSplineSurface, basis_matrices, clamped_knots
from ..geometry.curvature import mean_gaussian as surface_curvatures, normal as surface_normal
from ..geometry.fitting import closest_points, extend_surface, lsq_surface, thin_plate_gram
from ..ranges import check_fields, number
from .weingarten_relation import DERIVATIVES, RELATIONS, mean_gaussian, relation_features, surface_features

__all__ = ["WeingartenOptions", "WeingartenFit", "shape_problem", "weingarten_fit"]

FORMULATIONS = ("closed", "aux")
_STATUS = ("running", "converged", "max_iter", "stalled")


@dataclasses.dataclass(frozen=True)
class WeingartenOptions:
    """Options of `weingarten_fit` (validated on construction).

    Attributes:
      relation: "quadratic" (Eq. 6), "linear" (2 lambda K + mu H + p = 0) or
        "none" (plain B-spline extension, no optimisation).
      formulation: "closed" (k|k| closed form) or "aux" (paper's kbar unknowns).
      n_ctrl, degree: control net and degrees of the Weingarten surface.
      extension: extension of the target beyond each side of the panel, m;
        None: ``plane_offset + margin`` (0.05 m, a 205 mm panel grows to ~1.5x).
      plane_offset, margin: m, used for the default extension (the section
        planes of the supports sit ``plane_offset`` outside the panel).
      relation_samples: relation sample grid over the extended domain.
      closeness_samples: closeness sample grid over the panel.
      closeness, fairness: dimensionless weights w_c n_c and w_f (relation
        weight w_W = 1 / n_W); fairness multiplies the thin-plate Gram matrix
        normalised to unit mean diagonal.
      max_iter: LM iteration cap; ftol: stop when an accepted step lowers the
        cost by less than ftol (relative); gtol: stop when |gradient|_inf < gtol.
      bound_tol: share of the balance below which a bound is reported active.
      fairness_reference: "start" (fairness of C - C0) or "zero" (of C).
    """

    relation: str = "quadratic"
    formulation: str = "closed"
    n_ctrl: tuple[int, int] = number((8, 8), "[2, 30]", integer=True)
    degree: tuple[int, int] = number((4, 4), "[1, 10]", integer=True)
    extension: float | None = number(None, "[0, 1]", "m")
    plane_offset: float = number(0.02, "[0, 1]", "m")
    margin: float = number(0.03, "[0, 1]", "m")
    relation_samples: tuple[int, int] = number((20, 20), "[2, 100]", integer=True)
    closeness_samples: tuple[int, int] = number((24, 24), "[2, 100]", integer=True)
    closeness: float = number(1.0, "(0, 1e6]")
    fairness: float = number(1e-4, "[0, 1e6]")
    max_iter: int = number(100, "[1, 10000]", integer=True)
    ftol: float = number(1e-4, "(0, 1]")
    gtol: float = number(1e-14, "[0, 1]")
    bound_tol: float = number(1e-3, "(0, 1]")
    fairness_reference: str = "start"

    def __post_init__(self):
        check_fields(self)
        for name, allowed in (("relation", RELATIONS), ("formulation", FORMULATIONS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: expected one of {allowed}, found {getattr(self, name)!r}")
        if self.fairness_reference not in ("start", "zero"):
            raise ValueError(f"fairness_reference: expected 'start' or 'zero', found {self.fairness_reference!r}")
        for name in ("n_ctrl", "degree", "relation_samples", "closeness_samples"):
            object.__setattr__(self, name, tuple(int(k) for k in np.broadcast_to(getattr(self, name), (2,))))
        if any(n < d + 1 for n, d in zip(self.n_ctrl, self.degree)):
            raise ValueError(f"n_ctrl must exceed degree by at least one, found n_ctrl {self.n_ctrl}, degree {self.degree}")

    @property
    def extension_m(self) -> float:
        """Extension beyond each side of the panel, m."""
        return self.plane_offset + self.margin if self.extension is None else float(self.extension)


@dataclasses.dataclass(frozen=True)
class WeingartenFit:
    """Result of `weingarten_fit`.

    Attributes:
      surface: extended Weingarten surface on [0, 1]^2 (metres, normal of the target).
      panel_box: (u0, u1, v0, v1), the panel region in the surface's parameters.
      lam, mu, p: coefficients of the relation with p = -1 (the scale is free):
        lam in m^2, mu in m (per unit |p|); for relation="none" fitted by NNLS.
      rms_relation, max_relation: relation residual / |p| on a 41 x 41 grid of [0, 1]^2.
      rms_distance, max_distance: closest-point distance (m) of the target panel
        (41 x 41 grid, boundary included) to the surface.
      iterations: LM iterations (rejected steps included); status: "converged",
        "max_iter", "stalled" (damping blew up) or "none" (relation="none").
      active_bounds: names among ("lam", "mu", "p") whose term share < bound_tol.
      shares: (lam, mu, p) shares of the balance RMS|lam f1| + RMS|mu f2| + |p| (same grid).
      cost: final objective E; setup_s, compile_s, run_s: seconds for the numpy
        preparation, the jit compilation (0 when cached) and the solve.
      options: the `WeingartenOptions` used.
    """

    surface: BSplineSurface
    panel_box: tuple[float, float, float, float]
    lam: float
    mu: float
    p: float
    rms_relation: float
    max_relation: float
    rms_distance: float
    max_distance: float
    iterations: int
    status: str
    active_bounds: tuple[str, ...]
    shares: tuple[float, float, float]
    cost: float
    setup_s: float
    compile_s: float
    run_s: float
    options: WeingartenOptions


class _Data(NamedTuple):
    """Arrays of one problem (scaled coordinates), inputs of the jitted solvers."""

    Dw: jax.Array  # (5, n_W, n) basis derivative products at the relation samples
    Bc: jax.Array  # (n_c, n) basis values at the closeness samples
    Y: jax.Array  # (n_c, 3) target points
    R: jax.Array  # (n, n) thin-plate Gram matrix, unit mean diagonal
    Hlin: jax.Array  # (3n, 3n) constant J^T J block of closeness + fairness
    blin: jax.Array  # (3n,) its right-hand side: J^T r_lin = Hlin x - blin
    w: jax.Array  # (4,) weights w_W, w_c, w_f, w_aux
    Cref: jax.Array  # (n, 3) reference of the fairness term (the start surface)
    scale: jax.Array  # (2,) coefficient scales s_1, s_2 (scaled units)


def _derivs(C, data):
    """Surface derivatives (n_W, 5, 3) at the relation samples for control points C (n, 3)."""
    return jnp.einsum("kin,nd->ikd", data.Dw, C)


def _tensor(Bu, Bv):
    """Rows of the tensor-product basis at grid nodes: (m_u * m_v, n_u * n_v)."""
    return (Bu[:, None, :, None] * Bv[None, :, None, :]).reshape(len(Bu) * len(Bv), -1)


def _panel_surface(panel) -> BSplineSurface:
    surface = getattr(panel, "surface", panel)
    if not isinstance(surface, BSplineSurface):
        raise ValueError(f"panel: expected a Panel (with .surface) or a BSplineSurface, found {type(panel).__name__}")
    return surface


def _prepare(target: BSplineSurface, opts: WeingartenOptions, law: str):
    """Numpy setup in scaled coordinates X' = (X - centre) / L.

    Returns (data, C0 (n, 3) start control points, NNLS (lam, mu) on C0 (scaled
    units), knots, panel box (u0, u1, v0, v1), centre (3,) m, L m).
    """
    ext, box = extend_surface(target, opts.extension_m)
    knots = tuple(clamped_knots(opts.n_ctrl[i], opts.degree[i]) for i in range(2))
    g = [np.linspace(0, 1, 4 * n) for n in opts.n_ctrl]
    U, V = np.meshgrid(*g, indexing="ij")
    fit0 = lsq_surface(np.asarray(ext(U, V)).reshape(-1, 3), np.stack([U.ravel(), V.ravel()], 1), knots, opts.degree)
    s, t = (np.linspace(0, 1, m) for m in opts.closeness_samples)
    S, T = np.meshgrid(s, t, indexing="ij")
    Y = np.asarray(target(S, T)).reshape(-1, 3)
    centre = Y.mean(axis=0)
    L = float(np.sqrt(np.mean(np.sum((Y - centre) ** 2, axis=1))))  # RMS radius of the panel, m
    bu = [basis_matrices(knots[i], opts.degree[i], np.linspace(0, 1, opts.relation_samples[i]), 2) for i in range(2)]
    Dw = np.stack([_tensor(bu[0][a], bu[1][b]) for a, b in DERIVATIVES])
    Bc = _tensor(*(basis_matrices(knots[i], opts.degree[i], box[2 * i] + x * (box[2 * i + 1] - box[2 * i]), 0)[0]
                   for i, x in enumerate((s, t))))
    R = thin_plate_gram(knots, opts.degree)
    R = R * len(R) / np.trace(R)
    w = np.array([1.0 / Dw.shape[1], opts.closeness / len(Bc), opts.fairness, 1.0])
    Yn = (Y - centre) / L
    A = w[1] * Bc.T @ Bc + w[2] * R
    eye = np.eye(3)
    C0 = (np.asarray(fit0.control_points).reshape(-1, 3) - centre) / L
    Cref = C0 if opts.fairness_reference == "start" else np.zeros_like(C0)
    blin = (w[1] * Bc.T @ Yn + w[2] * R @ Cref).ravel()
    data = _Data(Dw, Bc, Yn, R, np.kron(A, eye), blin, w, Cref, np.ones(2))
    data = jax.tree.map(jnp.asarray, data)
    coef, f0 = _nnls_coefficients(jnp.asarray(C0), data, law, target)
    data = data._replace(scale=jnp.asarray(1.0 / np.sqrt(np.mean(f0**2, axis=0))))
    return data, C0, coef, knots, box, centre, L


def _nnls_coefficients(C, data, relation, target: BSplineSurface):
    """(lam, mu) >= 0 minimising |lam f1 + mu f2 - 1| at the relation samples (p = -1)."""
    f = np.asarray(_objective(C, 0.0, 0.0, data, relation)[1])
    if not np.all(np.isfinite(f)):
        raise ValueError("target: curvature is not finite at some samples (degenerate parameterisation)")
    coef, _ = nnls(f, np.ones(len(f)))
    if not np.any(coef > 0):
        raise ValueError(f"{_BOWL}; {_shape_advice(*_shape(target))}")
    return coef, f


_BOWL = "a membrane under suction makes only panels that sag like a bowl (mean curvature H > 0 with the normal up)"


def shape_problem(panel) -> str | None:
    """Why no membrane under suction can make ``panel`` at all, or None; NumPy, milliseconds, nothing compiled.

    From the normal and the mean curvature H on a 12 x 12 grid of the panel (u, v in [0.05, 0.95]):
    refused are a normal pointing down (-y), a flat panel (|H| times the panel's diagonal below 1e-3
    everywhere) and a panel that nowhere sags (H <= 0 at every sample, a dome): a membrane in
    tension under suction bends towards the box wherever it is free. :func:`weingarten_fit` asks
    this first, so such a panel is refused before its fit is compiled.
    """
    H, n_up, size = _shape(_panel_surface(panel))
    if n_up < 0 or np.max(np.abs(H)) * size < 1e-3 or np.max(H) <= 0:
        return f"{_BOWL}; {_shape_advice(H, n_up, size)}"
    return None


def _shape(target: BSplineSurface):
    """(H (144,) 1/m, mean y of the unit normal, diagonal of the bounding box m) on the 12 x 12 grid."""
    u = np.linspace(0.05, 0.95, 12)
    d = target.grid_derivatives(u, u, 2)
    size = float(np.linalg.norm(np.ptp(d[(0, 0)].reshape(-1, 3), axis=0)))
    return surface_curvatures(d)[0].ravel(), float(np.mean(surface_normal(d)[..., 1])), size


def _shape_advice(H, n_up: float, size: float) -> str:
    """What a panel of mean curvatures ``H`` is instead of a bowl, and what to do about it."""
    if n_up < 0:
        return ("its normal points down (-y): reverse its orientation (swap the u or v direction of its "
                "control points)")
    if np.max(np.abs(H)) * size < 1e-3:
        return "this panel is flat, and a flat panel needs no flexible mold"
    if np.median(H) < 0:
        return (f"this one bulges up like a dome (H from {H.min():.3g} to {H.max():.3g} 1/m): design it turned "
                "over (mirrored in y), a bowl, and cast the panel on that mold")
    return (f"this one's mean curvature changes sign (H from {H.min():.3g} to {H.max():.3g} 1/m), and no "
            "suction pressure fits it")


# --- closed formulation: unknowns x = [C (3n), a, b] ----------------------------


_A = 30.0  # log-range of the coefficients about their scales


def _coefficients(ab, scale):
    """(lambda, mu) (2,) and their derivatives (2,) w.r.t. the unknowns (a, b)."""
    t = jnp.tanh(ab / _A)
    c = scale * jnp.exp(_A * t)
    return c, c * (1.0 - t * t)


def _unknowns(coef, scale):
    """Inverse of `_coefficients` (numpy), coefficients clipped into the open range."""
    t = np.clip(np.log(np.asarray(coef) / np.asarray(scale)) / _A, -0.999, 0.999)
    return _A * np.arctanh(t)


def _unpack(x, n, scale):
    """Control points (n, 3), lambda, mu, d(lambda, mu)/d(a, b) from x = [C, a, b, ...]."""
    c, dc = _coefficients(x[3 * n: 3 * n + 2], scale)
    return x[: 3 * n].reshape(n, 3), c[0], c[1], dc


def _lin_cost(C, data):
    rc = data.Bc @ C - data.Y
    dC = C - data.Cref
    return 0.5 * (data.w[1] * jnp.sum(rc * rc) + data.w[2] * jnp.sum(dC * (data.R @ dC)))


def _lin_grad(x3n, data):
    return data.Hlin @ x3n - data.blin


@partial(jax.jit, static_argnames="relation")
def _objective(C, lam, mu, data, relation):
    """Objective E of the closed formulation (scalar) and the features (n_W, 2) at the relation samples."""
    r, f, _ = _relation_rows(C, lam, mu, data, relation)
    return 0.5 * data.w[0] * jnp.sum(r * r) + _lin_cost(C, data), f


def _relation_rows(C, lam, mu, data, relation):
    D = _derivs(C, data)  # (n_W, 5, 3)
    f = relation_features(D, relation)  # (n_W, 2)
    return lam * f[:, 0] + mu * f[:, 1] - 1.0, f, D


class _Lin(NamedTuple):
    cost: jax.Array
    g: jax.Array
    H: jax.Array
    frozen: tuple = ()  # aux formulation: (s*, sigma*)


def _closed_cost(x, lin, data, relation):
    n = data.Bc.shape[1]
    C, lam, mu, _ = _unpack(x, n, data.scale)
    r = _relation_rows(C, lam, mu, data, relation)[0]
    return 0.5 * data.w[0] * jnp.sum(r * r) + _lin_cost(C, data)


def _closed_linearize(x, data, relation):
    n = data.Bc.shape[1]
    C, lam, mu, dc = _unpack(x, n, data.scale)
    r, f, D = _relation_rows(C, lam, mu, data, relation)
    Jf = jax.vmap(jax.jacrev(partial(relation_features, relation=relation)))(D)  # (n_W, 2, 5, 3)
    gD = lam * Jf[:, 0] + mu * Jf[:, 1]  # dr/dD, (n_W, 5, 3)
    JC = jnp.einsum("ikd,kin->ind", gD, data.Dw).reshape(len(r), 3 * n)  # chain rule through the bases
    sw = jnp.sqrt(data.w[0])
    J = sw * jnp.concatenate([JC, f * dc], 1)
    H = (J.T @ J).at[: 3 * n, : 3 * n].add(data.Hlin)
    g = (J.T @ (sw * r)).at[: 3 * n].add(_lin_grad(x[: 3 * n], data))
    return _Lin(0.5 * data.w[0] * jnp.sum(r * r) + _lin_cost(C, data), g, H)


def _cho_solve(A, b):
    """Solve A x = b for a small SPD matrix A (N, N) by Cholesky, in plain XLA ops.

    Left-looking Cholesky and two triangular sweeps in `lax.fori_loop`. About 1 ms
    for N = 194; used instead of LAPACK's potrf, whose OpenBLAS threads can stall
    for ~100 ms per call on a loaded 2-core machine (measured; see docs/weingarten.md).
    """
    n, idx = A.shape[0], jnp.arange(A.shape[0])

    def column(j, L):
        v = A[:, j] - L @ jnp.where(idx < j, L[j], 0.0)
        d = jnp.sqrt(v[j])
        return L.at[:, j].set(jnp.where(idx > j, v / d, 0.0).at[j].set(d))

    L = jax.lax.fori_loop(0, n, column, jnp.zeros_like(A))
    y = jax.lax.fori_loop(0, n, lambda i, y: y.at[i].set((b[i] - L[i] @ y) / L[i, i]), jnp.zeros_like(b))
    return jax.lax.fori_loop(
        0, n, lambda k, x: x.at[n - 1 - k].set((y[n - 1 - k] - L[:, n - 1 - k] @ x) / L[n - 1 - k, n - 1 - k]),
        jnp.zeros_like(b))


def _scaling(diag, n):
    """Marquardt scaling: one value per control point (mean of its 3 entries, rotation invariant)."""
    dC = jnp.repeat(diag[: 3 * n].reshape(n, 3).mean(1), 3)
    d = jnp.concatenate([dC, diag[3 * n:]])
    return jnp.maximum(d, 1e-12 * jnp.max(d) + 1e-300)


def _closed_solve(lin, damp, data):
    n = data.Bc.shape[1]
    D = _scaling(jnp.diag(lin.H), n)
    dx = _cho_solve(lin.H + jnp.diag(damp * D), -lin.g)
    return dx, 0.5 * dx @ (damp * D * dx - lin.g)


# --- auxiliary formulation (Sec. 5.2): x = [C (3n), a, b, kbar (n_W, 2)] ---------


def _aux_features(D):
    """(2H^2 - K, 2H) (..., 2): k_{1,2}^2 = 2H^2 - K +- 2H sqrt(H^2 - K)."""
    H, K = mean_gaussian(D)
    return jnp.stack([2.0 * H * H - K, 2.0 * H], -1)


def _aux_rows(x, frozen, data):
    """Residuals (n_W, 3): [e1, e2, r] unweighted, the features, D."""
    n, nw = data.Bc.shape[1], data.Dw.shape[1]
    C, lam, mu, _ = _unpack(x, n, data.scale)
    kb = x[3 * n + 2:].reshape(nw, 2)
    s, sig = frozen
    D = _derivs(C, data)
    q = _aux_features(D)
    e1 = q[:, 0] + s * q[:, 1] - sig[:, 0] * kb[:, 0]
    e2 = q[:, 0] - s * q[:, 1] - sig[:, 1] * kb[:, 1]
    r = lam * (kb[:, 0] + kb[:, 1]) + mu * q[:, 1] - 1.0
    return jnp.stack([e1, e2, r], 1), q, D


def _aux_weights(data):
    sw = jnp.sqrt(data.w[0])
    return jnp.stack([sw * data.w[3], sw * data.w[3], sw])  # rows e1, e2, r


def _aux_cost(x, lin, data, relation):
    n = data.Bc.shape[1]
    E, _, _ = _aux_rows(x, lin.frozen, data)
    return 0.5 * jnp.sum((E * _aux_weights(data)) ** 2) + _lin_cost(x[: 3 * n].reshape(n, 3), data)


def _freeze(x, data):
    """(s*, sigma*) at x: sqrt(H^2 - K) of the surface (guarded) and the signs of kbar."""
    n, nw = data.Bc.shape[1], data.Dw.shape[1]
    D = _derivs(x[: 3 * n].reshape(n, 3), data)
    H, K = mean_gaussian(D)
    kb = x[3 * n + 2:].reshape(nw, 2)
    return jnp.sqrt(jnp.maximum(H * H - K, 0.0)), jnp.where(kb >= 0, 1.0, -1.0)


def _aux_linearize(x, data, relation):
    n, nw = data.Bc.shape[1], data.Dw.shape[1]
    frozen = _freeze(x, data)
    s, sig = frozen
    C, lam, mu, dc = _unpack(x, n, data.scale)
    kb = x[3 * n + 2:].reshape(nw, 2)
    E, q, D = _aux_rows(x, frozen, data)
    wr = _aux_weights(data)
    Jq = jax.vmap(jax.jacrev(_aux_features))(D)  # (n_W, 2, 5, 3)
    gD = jnp.stack([Jq[:, 0] + s[:, None, None] * Jq[:, 1], Jq[:, 0] - s[:, None, None] * Jq[:, 1], mu * Jq[:, 1]], 1)
    JC = jnp.einsum("irkd,kin->irnd", gD, data.Dw).reshape(nw, 3, 3 * n)
    zero = jnp.zeros(nw)
    Jp = jnp.stack([jnp.stack([zero, zero], -1), jnp.stack([zero, zero], -1),
                    jnp.stack([dc[0] * (kb[:, 0] + kb[:, 1]), dc[1] * q[:, 1]], -1)], 1)
    Jc = wr[None, :, None] * jnp.concatenate([JC, Jp], 2)  # (n_W, 3, N)
    Jk = wr[None, :, None] * jnp.stack([jnp.stack([-sig[:, 0], zero], -1), jnp.stack([zero, -sig[:, 1]], -1),
                                        jnp.stack([lam + zero, lam + zero], -1)], 1)  # (n_W, 3, 2)
    Ew = E * wr
    Hcc = jnp.einsum("irN,irM->NM", Jc, Jc).at[: 3 * n, : 3 * n].add(data.Hlin)
    gc = jnp.einsum("irN,ir->N", Jc, Ew).at[: 3 * n].add(_lin_grad(x[: 3 * n], data))
    gk = jnp.einsum("ira,ir->ia", Jk, Ew)
    cost = 0.5 * jnp.sum(Ew * Ew) + _lin_cost(C, data)
    blocks = (jnp.einsum("ira,irb->iab", Jk, Jk), jnp.einsum("irN,ira->iNa", Jc, Jk), gk)
    return _Lin(cost, jnp.concatenate([gc, gk.ravel()]), (Hcc, blocks), frozen)


def _aux_solve(lin, damp, data):
    """Damped normal equations with the per-sample kbar unknowns eliminated (Schur complement)."""
    n = data.Bc.shape[1]
    Hcc, (Akk, Hck, gk) = lin.H
    N = Hcc.shape[0]
    gc = lin.g[:N]
    Dc = _scaling(jnp.diag(Hcc), n)
    Dk = jnp.maximum(jnp.diagonal(Akk, axis1=1, axis2=2), 1e-300)  # (n_W, 2)
    A = Akk + damp * jax.vmap(jnp.diag)(Dk)  # (n_W, 2, 2), inverted in closed form
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    Ainv = jnp.stack([jnp.stack([A[:, 1, 1], -A[:, 0, 1]], -1), jnp.stack([-A[:, 1, 0], A[:, 0, 0]], -1)], 1) / det[:, None, None]
    W = jnp.einsum("iNa,iab->iNb", Hck, Ainv)
    S = Hcc + jnp.diag(damp * Dc) - jnp.einsum("iNb,iMb->NM", W, Hck)
    dc = _cho_solve(S, -(gc - jnp.einsum("iNb,ib->N", W, gk)))
    dk = -jnp.einsum("iab,ib->ia", Ainv, gk + jnp.einsum("iNa,N->ia", Hck, dc))
    dx = jnp.concatenate([dc, dk.ravel()])
    D = jnp.concatenate([Dc, Dk.ravel()])
    return dx, 0.5 * dx @ (damp * D * dx - lin.g)


_MODELS = {"closed": (_closed_linearize, _closed_cost, _closed_solve), "aux": (_aux_linearize, _aux_cost, _aux_solve)}


@partial(jax.jit, static_argnames=("relation", "formulation", "max_iter"))
def _lm(x0, data, ftol, gtol, *, relation, formulation, max_iter):
    """Levenberg-Marquardt with Nielsen damping; returns (x, cost, iterations, status).

    The linearisation is recomputed only after an accepted step (one copy in the
    compiled loop, behind `lax.cond`); a rejected step only raises the damping.
    """
    linearize, cost_fn, solve = _MODELS[formulation]

    def body(st):
        x, lin, fresh, damp, nu, it, _ = st
        lin = jax.lax.cond(fresh, lambda: lin, lambda: linearize(x, data, relation))
        dx, pred = solve(lin, damp, data)
        xn = x + dx
        cn = cost_fn(xn, lin, data, relation)
        rho = (lin.cost - cn) / pred
        ok = (pred > 0) & (rho > 0) & jnp.isfinite(cn)
        damp = jnp.where(ok, damp * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), damp * nu)
        nu = jnp.where(ok, 2.0, 2.0 * nu)
        it = it + 1
        small = ok & ((lin.cost - cn) <= ftol * lin.cost) | (jnp.max(jnp.abs(lin.g)) <= gtol)
        status = jnp.where(small, 1, jnp.where(it >= max_iter, 2, jnp.where(damp > 1e16, 3, 0)))
        return jnp.where(ok, xn, x), lin, ~ok, damp, nu, it, status

    lin0 = jax.tree.map(jnp.zeros_like, jax.eval_shape(partial(linearize, relation=relation), x0, data))
    st = (x0, lin0, jnp.asarray(False), jnp.asarray(1e-3), jnp.asarray(2.0), jnp.asarray(0), jnp.asarray(0))
    x, lin, _, _, _, it, status = jax.lax.while_loop(lambda s: s[-1] == 0, body, st)
    return x, lin.cost, it, status


COMPILED_SOLVERS: dict = {}
"""The AOT-compiled LM solvers, keyed on (formulation, relation, max_iter, argument shapes and
dtypes): compiled once per key, so that ``WeingartenFit.compile_s`` is 0 on a repeat;
``COMPILED_SOLVERS.clear()`` forgets them."""


def _compiled(opts: WeingartenOptions, args):
    """AOT-compiled solver for these options and shapes, cached in :data:`COMPILED_SOLVERS`;
    (executable, compile seconds)."""
    key = (opts.formulation, opts.relation, opts.max_iter, tuple((a.shape, a.dtype) for a in jax.tree.leaves(args)))
    if key in COMPILED_SOLVERS:
        return COMPILED_SOLVERS[key], 0.0
    t = time.perf_counter()
    fn = partial(_lm, formulation=opts.formulation, relation=opts.relation, max_iter=opts.max_iter)
    exe = jax.jit(fn).lower(*args).compile()
    COMPILED_SOLVERS[key] = exe
    return exe, time.perf_counter() - t


def weingarten_fit(panel, options: WeingartenOptions | None = None) -> WeingartenFit:
    """Fit a Weingarten surface to the extended target panel (paper Sec. 4.2, 5.2).

    Args:
      panel: a `flexmold_jax.panels.Panel` or a `BSplineSurface` covering exactly
        the panel (metres; normal S_u x S_v towards the open side of the membrane).
      options: `WeingartenOptions` (default: quadratic relation, closed form, LM).
    Returns:
      `WeingartenFit` (see its docstring; the module docstring gives the objective).
    """
    opts = WeingartenOptions() if options is None else options
    if not isinstance(opts, WeingartenOptions):
        raise ValueError(f"options: expected WeingartenOptions or None, found {type(opts).__name__}")
    target = _panel_surface(panel)
    problem = shape_problem(target)
    if problem:
        raise ValueError(problem)
    t0 = time.perf_counter()
    law = "quadratic" if opts.relation == "none" else opts.relation
    data, C0, (lam, mu), knots, box, centre, L = _prepare(target, opts, law)
    C, n = C0, len(C0)
    compile_s = run_s = 0.0
    iterations, status = 0, "none"
    if opts.relation != "none":
        scale = np.asarray(data.scale)
        lam, mu = max(lam, 1e-2 * scale[0]), max(mu, 1e-2 * scale[1])  # start inside the bounds
        x0 = np.r_[C0.ravel(), _unknowns((lam, mu), scale)]
        if opts.formulation == "aux":
            data = data._replace(w=data.w.at[3].set(lam))  # aux rows in units of the relation
            x0 = np.r_[x0, np.asarray(_kbar(jnp.asarray(C0), data)).ravel()]
        args = (jnp.asarray(x0), data, jnp.asarray(opts.ftol), jnp.asarray(opts.gtol))
        exe, compile_s = _compiled(opts, args)
        t1 = time.perf_counter()
        x, _, it, st = jax.block_until_ready(exe(*args))
        run_s = time.perf_counter() - t1
        C, lam, mu, _ = (np.asarray(v) for v in _unpack(x, n, data.scale))
        iterations, status = int(it), _STATUS[int(st)]
    surface = BSplineSurface(C.reshape(opts.n_ctrl + (3,)) * L + centre, opts.degree, knots)
    fit = _summarise(target, surface, box, float(lam), float(mu), data, C, L, opts, law, iterations, status)
    setup_s = time.perf_counter() - t0 - compile_s - run_s
    return dataclasses.replace(fit, setup_s=setup_s, compile_s=compile_s, run_s=run_s)


@jax.jit
def _kbar(C, data):
    """(n_W, 2) k_i |k_i| of the surface with control points C (scaled units)."""
    D = _derivs(C, data)
    H, K = mean_gaussian(D)
    s = jnp.sqrt(jnp.maximum(H * H - K, 0.0))
    k = jnp.stack([H + s, H - s], 1)
    return k * jnp.abs(k)


def _summarise(target, surface, box, lam, mu, data, C, L, opts, law, iterations, status):
    """`WeingartenFit` with statistics on independent 41 x 41 grids (timings filled in by the caller)."""
    g = np.linspace(0, 1, 41)
    S, T = np.meshgrid(g, g, indexing="ij")
    lam, mu = lam * L**2, mu * L  # physical units (per unit |p|)
    f = np.asarray(surface_features(surface, S, T, law)).reshape(-1, 2)
    r = lam * f[:, 0] + mu * f[:, 1] - 1.0
    terms = np.array([lam * np.sqrt(np.mean(f[:, 0] ** 2)), mu * np.sqrt(np.mean(f[:, 1] ** 2)), 1.0])
    shares = terms / terms.sum()
    active = tuple(name for name, sh in zip(("lam", "mu", "p"), shares) if sh < opts.bound_tol)
    uv0 = np.stack([box[0] + S.ravel() * (box[1] - box[0]), box[2] + T.ravel() * (box[3] - box[2])], 1)
    dist = closest_points(surface, np.asarray(target(S, T)).reshape(-1, 3), uv0)[1]
    cost = float(_objective(jnp.asarray(C), lam / L**2, mu / L, data, law)[0])
    return WeingartenFit(
        surface, tuple(float(b) for b in box), float(lam), float(mu), -1.0,
        float(np.sqrt(np.mean(r * r))), float(np.abs(r).max()), float(np.sqrt(np.mean(dist**2))), float(dist.max()),
        iterations, status, active, tuple(float(sh) for sh in shares), cost, 0.0, 0.0, 0.0, opts,
    )
