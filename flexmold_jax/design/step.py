"""One local-global step of the inverse design (paper Sec. 5.4) on a frozen-contact model.

A round of the design starts from a deflated machine state. With its contact set
frozen (the design vertices stay pinned where they stuck), the interior
equilibrium is a smooth function of the design DOFs and of p:
:class:`FrozenContact` holds that model, and :class:`LoopState` the current
design on it (membrane, pressure, pose, centerline nodes). A step is

* local: point-to-plane ICP of the pose (Eq. 13), :meth:`FrozenContact.icp`;
* global: an update of the design DOFs from dD/dx_d by one adjoint solve
  (Eq. 14-15), by one of the optimisers of :mod:`.optimizers`;
* relax: the interior re-solved at p with the moved design vertices held
  (:meth:`FrozenContact.try_move`, which keeps a move only if D drops).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import numpy as np

from ..machine.deflate import panel_load
from ..machine.interior import interior_problem, solve_interior
from ..machine.scene import MachineScene
from ..solve.equilibrium import solve_equilibrium
from ..solve.newton import FactorReuse
from .icp import icp_pose
from .objective import closest_points, point_to_plane
from .options import DesignOptions
from .parametrization import Parametrization, design_curves, parametrize
from .pressure import Target, objective_at

__all__ = ["LoopState", "FrozenContact"]


@dataclass(frozen=True)
class LoopState:
    """The design on a frozen-contact model.

    Attributes:
        x: (n, 3) membrane positions, m (the interior relaxed at ``p``).
        p: pressure, Pa.
        target: the :class:`~flexmold_jax.design.pressure.Target` at the current pose.
        nodes: (N, 3) centerline nodes, m (curve parametrization; None for vertex).
    """

    x: np.ndarray
    p: float
    target: Target
    nodes: np.ndarray | None

    def replace(self, **changes) -> "LoopState":
        return dataclasses.replace(self, **changes)


class FrozenContact:
    """The frozen-contact model of one deflated state (built once per round, not changed after).

    Args:
        scene: the machine with the round's supports.
        x, pinned, curve: the deflated state (n, 3) m, its pinned set (n,) and contact
            ids (n,); the design vertices, pipe normals and foot points come from it.
        opts: :class:`DesignOptions`.
        seed_xz: (2,) a point inside the contact ring (the posed target's centre), m: the
            interior sub-problem is the free region around it.
        radius: trust radius of the centerline nodes around their start, m (None: none).
        tangent: for ``contact_motion = "history"``, the deflation's support tangent.

    ``reuse``: the :class:`~flexmold_jax.solve.FactorReuse` the model's solves share
    (with ``opts.reuse_factor``): an explicit cache of one Cholesky factor.
    """

    def __init__(self, scene: MachineScene, x, pinned, curve, opts: DesignOptions, seed_xz, radius=None,
                 tangent=None):
        self.scene, self.opts, self.radius = scene, opts, radius
        self.mesh, self.F = scene.mesh, scene.mesh.F
        self.mat = scene.material_model
        self.load = panel_load(scene)
        self.pinned = np.asarray(pinned).copy()
        self.curve = np.asarray(curve).copy()
        self.x0 = np.array(x, dtype=float)
        self.param: Parametrization = parametrize(scene, self.x0, self.curve, opts, tangent)
        self.sub = None
        if opts.interior:
            try:
                self.sub = interior_problem(self.mesh, self.pinned, seed_xz, scene.bending)
            except ValueError:
                pass  # the ring is not closed: the full membrane
        self.sub_mesh = self.mesh if self.sub is None else self.sub.mesh
        self.sub_pinned = self.pinned if self.sub is None else ~self.sub.free
        self.reuse = FactorReuse() if opts.reuse_factor else None

    def start(self, p, target: Target) -> LoopState:
        """The state at the model's own deflated membrane."""
        return LoopState(self.x0.copy(), float(p), target, None if self.param.nodes0 is None else self.param.nodes0.copy())

    # -- evaluation -------------------------------------------------------------------------
    def objective(self, x, target: Target) -> float:
        """D (Eq. 13), m^2, of membrane positions x (n, 3) against the posed ``target``."""
        return objective_at(self.mesh, x, target)

    def solve(self, x, p):
        """The equilibrium of the model at p from x, for derivatives (raises on failure)."""
        return solve_equilibrium(self.sub_mesh, self.mat, x, self.sub_pinned, p, self.scene.gravity,
                                 bending=self.scene.bending, load=self.load, tol=self.scene.tol, ramp="none",
                                 throw=True)

    def value_grad(self, state: LoopState, wrt: str, p=None):
        """D and its gradient with respect to "p" (float) or "x" ((n, 3), design rows), correspondences fixed."""
        tg = state.target
        corr = closest_points(state.x, self.F, tg.posed)
        solved = {}

        def D(V, q):
            solved["sol"] = self.solve(V, q)
            return point_to_plane(solved["sol"].x, self.F, corr, tg.posed, weights=tg.weights)

        if wrt == "p":
            val, g = jax.value_and_grad(lambda q: D(state.x, q))(float(p))
        else:
            val, g = jax.value_and_grad(lambda V: D(V, state.p))(state.x)
        if self.reuse is not None:  # the next relaxations' chord steps start from the exact Hessian here
            solved["sol"].context.carry(self.reuse)
        return float(val), (float(g) if wrt == "p" else np.asarray(g))

    def relax(self, x, p):
        """Interior (or full) equilibrium at p with the pinned rows of x held; None if it fails."""
        if self.sub is None:
            sol = solve_equilibrium(self.mesh, self.mat, x, self.pinned, p, self.scene.gravity,
                                    bending=self.scene.bending, load=self.load, tol=self.scene.tol, ramp="auto",
                                    reuse=self.reuse)
        else:
            sol = solve_interior(self.sub, self.mat, x, p, self.scene.gravity, bending=self.scene.bending,
                                 load=self.load, tol=self.scene.tol, reuse=self.reuse)
        return np.asarray(sol.x) if sol.converged else None

    # -- the local and the global step --------------------------------------------------------
    def icp(self, state: LoopState) -> LoopState:
        """The state with the pose re-fitted by point-to-plane ICP (the local step)."""
        tg = state.target
        res = icp_pose(state.x, self.F, tg.points, tg.R, tg.t, tg.weights, dofs=self.opts.ablation.icp_dofs)
        return state.replace(target=tg.with_pose(res.R, res.t))

    def design_gradient(self, state: LoopState):
        """(D, dD/d DOFs (N, 3) projected on the node bases): one adjoint solve (Eq. 14-15)."""
        D0, G = self.value_grad(state, "x")
        return D0, self.param.project(self.param.pullback(G[self.param.dof_index]))

    def try_move(self, state: LoopState, delta, D0):
        """Move the design by ``delta`` (DOFs, (N, 3)) and relax; the new (state, D) if D < D0, else None.

        With a trust radius, each node's displacement from the round's start is first clipped to it."""
        if self.radius is not None:
            nodes0 = self.param.nodes0
            off = state.nodes + delta - nodes0
            norm = np.linalg.norm(off, axis=1, keepdims=True)
            delta = off * np.minimum(1.0, self.radius / np.maximum(norm, 1e-300)) - (state.nodes - nodes0)
        x = state.x.copy()
        x[self.param.dof_index] += self.param.move(delta)
        x = self.relax(x, state.p)
        if x is None:
            return None
        D = self.objective(x, state.target)
        if not D < D0:
            return None
        nodes = state.nodes + delta if self.opts.ablation.parametrization == "curve" else state.nodes
        return state.replace(x=x, nodes=nodes), D

    def curves(self, state: LoopState) -> list:
        """The support centerlines of the state's design, machine coordinates, m."""
        return design_curves(self.param, self.scene, state.x, self.curve, state.nodes, self.opts)

    def moved(self, state: LoopState) -> float | None:
        """The largest node move from the round's start, m (None without a trust radius)."""
        if self.radius is None:
            return None
        return float(np.max(np.linalg.norm(state.nodes - self.param.nodes0, axis=1)))
