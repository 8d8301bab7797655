"""The interior sub-problem: skip what the scene does not need (Sec. 5.4.2).

Once the contact ring around the panel is closed (pinned, no slip), the free
vertices inside it are cut off from the rest of the membrane except through
the ring. The sub-problem keeps only those free vertices and the elements whose
energy involves them (their full bending stencils, which may reach one vertex
beyond the ring), holding every other vertex fixed. Its equilibrium equations
are exactly the full problem's equations for the interior vertices, so with
the outside held at a full solution it reproduces that solution; after a change
of the ring or the pressure the outside would move slightly (bending couples
across a one-vertex band), which bounds the difference to a full re-solve.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from ..energy.api import shell_params
from ..mesh import Mesh
from ..solve.newton import NewtonOptions, newton_solve
from ..solve.solution import Solution

__all__ = ["InteriorProblem", "interior_problem", "solve_interior"]


@dataclass(frozen=True, eq=False)
class InteriorProblem:
    """Free vertices inside a closed contact ring and the elements that see them.

    Attributes:
        mesh: the restricted :class:`~flexmold_jax.Mesh` (same vertices, fewer elements).
        free: (n,) bool, the interior free vertices (everything else is fixed).
        full_free_dofs: number of free DOFs of the full problem, for the DOF reduction.
    """

    mesh: Mesh
    free: np.ndarray
    full_free_dofs: int

    @property
    def dof_reduction(self) -> float:
        """Full free DOFs / interior free DOFs."""
        return self.full_free_dofs / max(3 * int(self.free.sum()), 1)


def interior_problem(mesh: Mesh, pinned: np.ndarray, seed_xz=(0.0, 0.0), bending: bool = True) -> InteriorProblem:
    """Build the sub-problem of the free region containing the point ``seed_xz`` (rest x-z, m).

    Raises:
        ValueError: the region reaches the clamp (the contact ring is not closed)
            or the seed vertex is pinned.
    """
    n = mesh.n_vertices
    free = ~np.asarray(pinned)
    e = mesh.edges[free[mesh.edges[:, 0]] & free[mesh.edges[:, 1]]]
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = csgraph.connected_components(A, directed=False)
    seed = int(np.argmin(np.linalg.norm(mesh.V_rest[:, [0, 2]] - np.asarray(seed_xz), axis=1)))
    if not free[seed]:
        raise ValueError(f"the seed vertex {seed} at {seed_xz} is pinned; choose a point inside the ring")
    region = free & (label == label[seed])
    # vertices next to the clamp belong to the outer region: the ring must separate them
    clamp_nb = np.zeros(n, bool)
    b = mesh.boundary_vertex
    be = mesh.edges[b[mesh.edges[:, 0]] | b[mesh.edges[:, 1]]]
    clamp_nb[be.ravel()] = True
    if np.any(region & clamp_nb):
        raise ValueError("the contact ring is not closed: the free region around the seed reaches the clamp")
    stencil = mesh.stencil if bending else mesh.F
    faces = np.nonzero(region[stencil].any(axis=1))[0]
    return InteriorProblem(mesh.restrict(faces), region, 3 * int(free.sum()))


def solve_interior(problem: InteriorProblem, material, x, p, g=9.81, *, bending=True, load=None,
                   reuse=None, **options) -> Solution:
    """Equilibrium of the interior with every other vertex held at ``x`` (n, 3), m.

    ``reuse``: an optional :class:`~flexmold_jax.solve.FactorReuse` carried across re-solves
    of this sub-problem (chord steps; the same equilibrium). ``options``: NewtonOptions fields.

    Returns a :class:`~flexmold_jax.solve.Solution` over all vertices (outside unchanged).
    """
    from ..energy.shell import terms_for

    mesh = problem.mesh
    params = shell_params(mesh, material, p, g, load=load)
    terms = terms_for(params.material, p, g, bending)
    opts = NewtonOptions(**{"ramp": "none", **options})
    return newton_solve(mesh, params, terms, np.reshape(x, -1), ~problem.free, opts, reuse)
