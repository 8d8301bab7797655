"""The global step's optimisers (paper Sec. 5.4.2), each behind one small interface.

An optimiser has one method, ``step(model, state, opt_state) -> (outcome, state,
opt_state)``, where ``opt_state`` is its own state (None at the start of a round),
``model`` is a :class:`~flexmold_jax.design.step.FrozenContact`, ``state`` its
:class:`~flexmold_jax.design.step.LoopState` and ``outcome`` is
``(D, size, halvings)`` of the accepted step, or None when no step lowers D
(the round's steps end). :func:`optimizer_for` picks one by
``Ablations.optimizer``:

* :class:`SmoothedDescent` (recommended): the paper's smoothed gradient step
  (Eq. 16) with backtracking; ``size`` is the step length eta.
* :class:`GaussNewton`: Levenberg-Marquardt on the point-to-plane residuals,
  Jacobian from the sensitivity matrix (Eq. 15), damped in the smoothing metric;
  ``size`` is the damping mu.
* :class:`Optax`: optax L-BFGS (backtracked) or Adam on the raw gradient (the
  ablation of the smoothing); ``size`` is the largest update, m.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ..solve.sensitivity import sensitivity_matrix
from .objective import closest_points
from .options import DesignOptions

__all__ = ["SmoothedDescent", "GaussNewton", "Optax", "optimizer_for"]


@dataclass(frozen=True)
class SmoothedDescent:
    """The paper's global step: x_d <- x_d - eta (I + lambda_s L)^-1 dD/dx_d, backtracked on D.

    ``opt_state``: the step length eta to try first (None: ``step_length`` over the
    largest design-vertex move of the smoothed gradient); 1.5 times the last one taken.
    """

    step_length: float
    max_halvings: int

    def step(self, model, state, eta):
        D0, g = model.design_gradient(state)
        S = np.asarray(model.param.smooth(g))
        scale = float(np.max(np.linalg.norm(model.param.move(S), axis=1)))
        if not np.isfinite(scale) or scale == 0:
            return None, state, eta
        eta = self.step_length / scale if eta is None else eta
        for k in range(self.max_halvings + 1):
            moved = model.try_move(state, -eta * S, D0)
            if moved is not None:
                return (moved[1], eta, k), moved[0], 1.5 * eta
            eta *= 0.5
        return None, state, eta


@dataclass(frozen=True)
class GaussNewton:
    """Levenberg-Marquardt in the Sobolev metric M = I + lambda_s L; ``opt_state``: the damping mu."""

    max_halvings: int

    def step(self, model, state, mu):
        r, J = residual_jacobian(model, state)
        D0 = float(r @ r)
        JTJ, g = J.T @ J, J.T @ r
        basis = model.param.basis
        c = 3 if basis is None else basis.shape[2]
        M3 = sp.kron(model.param.M, sp.identity(c)).toarray()
        if mu is None:
            mu = 1e-3 * np.trace(JTJ) / np.trace(M3)
        for k in range(self.max_halvings + 1):
            a = -np.linalg.solve(JTJ + mu * M3, g).reshape(-1, c)
            delta = a if basis is None else np.einsum("nij,nj->ni", basis, a)
            moved = model.try_move(state, delta, D0)
            if moved is not None:
                mu = max(mu / 3, 1e-12 * np.trace(JTJ) / np.trace(M3))
                return (moved[1], mu, k), moved[0], mu
            mu *= 4
        return None, state, mu


@dataclass(frozen=True)
class Optax:
    """An optax transformation on the raw design gradient (no smoothing); L-BFGS steps backtracked.

    ``opt_state``: (optax state, accumulated DOF offset (N, 3)).
    """

    name: str
    learning_rate: float
    max_halvings: int
    n_dofs: int

    def _tx(self):
        import optax

        if self.name == "adam":
            return optax.adam(self.learning_rate)
        return optax.chain(optax.scale_by_lbfgs(), optax.scale(-1.0))

    def step(self, model, state, opt_state):
        inner, offset = (self._tx().init(jnp.zeros((self.n_dofs, 3))), None) if opt_state is None else opt_state
        D0, g = model.design_gradient(state)
        params = np.zeros_like(g) if offset is None else offset
        updates, inner = self._tx().update(jnp.asarray(g), inner, jnp.asarray(params))
        u = np.asarray(updates)
        backtrack = self.name == "lbfgs"
        for k in range(self.max_halvings + 1 if backtrack else 1):
            moved = model.try_move(state, u, D0 if backtrack else np.inf)
            if moved is not None:
                return (moved[1], float(np.abs(u).max()), k), moved[0], (inner, params + u)
            u = 0.5 * u
        return None, state, (inner, offset)


def optimizer_for(opts: DesignOptions, n_dofs: int):
    """The optimiser named by ``opts.ablation.optimizer`` (``n_dofs``: rows N of the DOF arrays)."""
    name = opts.ablation.optimizer
    if name == "gradient":
        return SmoothedDescent(opts.step_length, opts.max_halvings)
    if name == "gauss-newton":
        return GaussNewton(opts.max_halvings)
    return Optax(name, opts.ablation.learning_rate, opts.max_halvings, n_dofs)


def residual_jacobian(model, state):
    """Residuals r (k,) (D = |r|^2) and their Jacobian (k, c N) with respect to the design DOFs.

    dr/dx by autodiff per target point (sparse, correspondences fixed), chained with
    the sensitivity matrix of the interior equilibrium (Eq. 15); with node bases, the
    columns are the c basis directions per node.
    """
    tg, F, param = state.target, model.F, model.param
    corr = closest_points(state.x, F, tg.posed)
    idx = F[np.asarray(corr.face)]  # (k, 3) vertices of each closest face
    r, Jt = _point_residuals(state.x[idx], np.asarray(corr.bary), tg.posed, np.sqrt(tg.weights))
    k = r.shape[0]
    cols = (3 * idx[:, :, None] + np.arange(3)).reshape(k, 9)
    Jx = sp.csr_matrix((np.asarray(Jt).reshape(k, 9).ravel(), (np.repeat(np.arange(k), 9), cols.ravel())),
                       shape=(k, 3 * model.mesh.n_vertices))
    sol = model.solve(state.x, state.p)
    dof = param.dof_index
    sub_design = dof[model.sub_pinned[dof] & _in_mesh(model.sub_mesh)[dof]]
    S = sensitivity_matrix(sol, sub_design)  # (free dofs, 3 |sub_design|)
    free = np.nonzero(~np.repeat(model.sub_pinned, 3))[0]
    dd = (3 * sub_design[:, None] + np.arange(3)).ravel()
    Jd = Jx[:, free] @ S + Jx[:, dd].toarray()  # dr / d x_design (sub-problem design vertices)
    rows = np.searchsorted(dof, sub_design)
    A3 = param.B[(3 * rows[:, None] + np.arange(3)).ravel()]  # design vertex dofs <- design DOFs
    J = np.asarray(A3.T @ Jd.T).T  # (k, 3N)
    if param.basis is not None:  # (k, cN): the basis directions per node
        J = np.einsum("knj,nji->kni", J.reshape(k, -1, 3), param.basis).reshape(k, -1)
    return np.asarray(r), J


@jax.jit
def _point_residuals(tri, bary, posed, sw):
    """Point-to-plane residuals (k,) and their derivatives (k, 3, 3) with respect to the face vertices."""
    def one(t, b, y, w):
        n = jnp.cross(t[1] - t[0], t[2] - t[0])
        return w * jnp.dot(y - b @ t, n / jnp.linalg.norm(n))

    f = jax.vmap(jax.value_and_grad(one))
    return f(tri, bary, posed, sw)


def _in_mesh(mesh) -> np.ndarray:
    """(n,) bool: vertices used by the mesh's faces."""
    used = np.zeros(mesh.n_vertices, bool)
    used[mesh.F.ravel()] = True
    return used
