"""The derivative of a deflation with respect to the support centerlines, through its contact history.

The machine's final membrane depends on the boards not only through where the
stuck vertices are now but through *when and where* each of them stuck: a vertex
sticks where its path over a load step first touched a pipe (Sec. 5.3.2), and
that path depends on every vertex stuck before it. :func:`support_tangent`
differentiates the whole deflation with its discrete event sequence held fixed
(the same vertices stick in the same load steps, as under a small enough board
move): for each recorded projection, in order,

* the solved state's tangent ``dx_free = -H_ff^{-1} H_fp dx_pinned`` (exact
  Hessian at that state, Eq. 15), the pinned tangents being those of the clamp
  (zero) and of the vertices stuck so far;
* the stuck vertices' tangent from the projection rule itself: their path's first
  touch of the pipe (``contact.projection = "path"``, by the implicit function
  theorem on the crossing parameter) or their radial projection, differentiated
  in the state(s) and in the two centerline nodes of their segment.

A frozen contact set (``DesignOptions.contact_motion = "rigid" | "normal" |
"hybrid"``) guesses how the stuck membrane follows a board; this is the
first-order truth of the machine as simulated, for a fixed event sequence.
Moves large enough to change which vertices stick (in this mesh, a fraction of
the band edge) are outside it: the tangent is the derivative of one smooth piece
of a piecewise-smooth map.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.polyline import segment_feet
from ..solve.equilibrium import EquilibriumContext
from .deflate import DeflationResult, MachineRun
from .scene import MachineScene

__all__ = ["support_nodes", "support_tangent"]


def support_nodes(scene: MachineScene):
    """The design parameters the tangent is taken with respect to: every centerline node.

    Returns (nodes (N, 3) m, the supports' polylines concatenated; seg_nodes (S, 2) the
    node ids of each of ``scene.segments``'s segments)."""
    arrays = [s.array for s in scene.supports]
    offsets = np.cumsum([0] + [len(a) for a in arrays])
    seg_nodes = np.concatenate([o + np.stack([np.arange(len(a) - 1), np.arange(1, len(a))], 1)
                                for o, a in zip(offsets, arrays)])
    return np.concatenate(arrays), seg_nodes


def _foot(P, A, B):
    """The closest point (3,) to P (3,) on the segment A-B (traceable)."""
    return segment_feet(P[None], A[None], B[None], jnp)[1][0, 0]


def _radial(P, A, B, R):
    """P put on the pipe of radius R around segment AB along its closest-point direction."""
    c = _foot(P, A, B)
    d = P - c
    return c + R * d / jnp.linalg.norm(d)


def _first_touch(Xp, X, A, B, R, t0):
    """Where the path Xp -> X crosses the pipe, given the crossing parameter t0; differentiable in
    Xp, X, A, B by the implicit function theorem (one Newton correction with frozen slope)."""
    g = lambda t, Xp, X, A, B: jnp.linalg.norm(Xp + t * (X - Xp) - _foot(Xp + t * (X - Xp), A, B)) - R
    t0 = jax.lax.stop_gradient(t0)
    slope = jax.lax.stop_gradient(jax.grad(g)(t0, Xp, X, A, B))
    t = t0 - g(t0, Xp, X, A, B) / slope
    return _radial(Xp + t * (X - Xp), A, B, R)


def _padded(fn):
    """Batch ``fn`` over its arguments' first axis, padded to a power of two (few compilations)."""
    batched = jax.jit(jax.vmap(fn))

    def call(*args):
        k = len(args[0])
        size = 1 << max(int(np.ceil(np.log2(max(k, 1)))), 3)
        pad = [np.concatenate([a, np.repeat(a[-1:], size - k, axis=0)]) for a in map(np.asarray, args)]
        return [np.array(j[:k]) for j in batched(*pad)]
    return call


# Jacobians (3 x 3 blocks) of the stuck point in the state(s) and the segment's two nodes
_radial_jac = _padded(jax.jacfwd(_radial, argnums=(0, 1, 2)))
_touch_jac = _padded(jax.jacfwd(_first_touch, argnums=(0, 1, 2, 3)))


class _Tangents:
    """State tangents dx/dtheta (n, 3, K) of recorded states, from the stuck vertices' tangents T."""

    def __init__(self, scene: MachineScene, T):
        self.run, self.T = MachineRun(scene), T  # the parameters and terms the deflation solved with
        self.mesh = scene.mesh

    def __call__(self, x, p, pinned) -> np.ndarray:
        n, K = self.mesh.n_vertices, self.T.shape[2]
        out = np.zeros((n, 3, K))
        out[pinned] = self.T[pinned]
        Tp = self.T[pinned].reshape(-1, K)
        if not np.any(Tp):
            return out  # nothing stuck yet: the state does not depend on the boards
        ctx = EquilibriumContext(self.mesh, self.run.terms, np.asarray(pinned), self.run.params(p), np.reshape(x, -1))
        H = ctx.full_hessian()
        rhs = -(H[ctx.free_dofs][:, ctx.pin_dofs] @ Tp)
        out.reshape(3 * n, K)[ctx.free_dofs] = np.asarray(ctx.solve(jnp.asarray(rhs)))
        return out


def support_tangent(scene: MachineScene, deflation: DeflationResult, *, final_state: bool = False):
    """d(stuck vertex positions)/d(centerline nodes) of a recorded deflation (module docstring).

    Args:
        scene: the scene that was deflated.
        deflation: its :func:`~flexmold_jax.machine.deflate` result with ``record=True``.
        final_state: also return the tangent of every vertex of the final state.

    Returns:
        T (n, 3, 3N): for each vertex stuck on a board, how its position (m) moves per
        unit move (m) of each coordinate of the N nodes of :func:`support_nodes`
        (column 3 j + a: node j, axis a); zero rows elsewhere. With ``final_state``,
        (T, dX (n, 3, 3N)) where dX is the final membrane's tangent (free rows
        solved at the final state, pinned rows as T).
    """
    if deflation.history is None:
        raise ValueError("the deflation has no contact history: run deflate(..., record=True)")
    nodes, seg_nodes = support_nodes(scene)
    segments, _, seg_radius = scene.segments
    n, K = scene.mesh.n_vertices, 3 * nodes.shape[0]
    T = np.zeros((n, 3, K))
    tangent = _Tangents(scene, T)
    starts = {}  # id(start) -> its tangent
    for rec in deflation.history:
        hit, seg = rec["hit"], rec["seg"]
        X, R = rec["x"], seg_radius[seg]
        dX = tangent(X, rec["p"], rec["pinned"])[hit]  # (k, 3, K)
        A, B = segments[seg, 0], segments[seg, 1]
        a, b = seg_nodes[seg, 0], seg_nodes[seg, 1]
        jX, jA, jB = _radial_jac(X[hit], A, B, R)
        Th = np.einsum("kij,kjm->kim", jX, dX)
        c = np.nonzero(rec["touched"])[0]
        if len(c):  # stuck where the path from the step's start first touched the pipe
            key = id(rec["start"])
            if key not in starts:  # keep one: a load step's projections share its start
                starts = {key: tangent(*rec["start"])}
            Xp, Xc = np.asarray(rec["start"][0])[hit[c]], X[hit[c]]
            step = Xc - Xp
            t0 = np.einsum("ki,ki->k", rec["stuck"][c] - Xp, step) / np.einsum("ki,ki->k", step, step)
            jXp, jXc, jA[c], jB[c] = _touch_jac(Xp, Xc, A[c], B[c], R[c], t0)
            Th[c] = np.einsum("kij,kjm->kim", jXc, dX[c]) + np.einsum("kij,kjm->kim", jXp, starts[key][hit[c]])
        for k in range(hit.size):  # the stuck point moves with its segment's two nodes
            Th[k][:, 3 * a[k]:3 * a[k] + 3] += jA[k]
            Th[k][:, 3 * b[k]:3 * b[k] + 3] += jB[k]
        T[hit] = Th
    if not final_state:
        return T
    sol = deflation.solution
    return T, tangent(sol.x, deflation.pressure, deflation.pinned)

