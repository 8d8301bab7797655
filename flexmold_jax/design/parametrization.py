"""What a design moves (paper Sec. 5.4): the design DOFs and how the stuck membrane follows them.

The design vertices are the membrane vertices stuck on a board (``curve >= 0``).
In the recommended "curve" parametrization the design DOFs are displacements of
the support centerlines' nodes (corner ends two boards share are one node), each
restricted to a basis of directions normal to its centerline
(``DesignOptions.curve_directions``); a design vertex then moves with its pipe's
cross-section, interpolated linearly in arc length between the nodes, and mapped
by the contact model ``Ablations.contact_motion`` (:func:`contact_follow`). In the
paper's "vertex" parametrization every design vertex is a DOF of its own.

The smoothing of Eq. 16 acts on the design DOFs: ``(I + lambda_s L)^-1`` with the
metric graph Laplacian of the node chain (curve) or of the design-vertex graph
(vertex), ``lambda_s = (smoothing * mean edge)^2``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..machine.scene import MachineScene
from .curves import arc_parameter, extract_curve
from .options import FOLLOW_MODELS, DesignOptions
from .smoothing import design_graph, mean_edge_length, ring_laplacian, smoothing_operator

__all__ = ["Parametrization", "parametrize", "design_curves", "contact_follow", "curve_nodes", "normal_bases", "in_plane_bases",
           "plane_fit"]


@dataclass(frozen=True)
class Parametrization:
    """The design DOFs of one deflated state and their maps to the design vertices.

    Attributes:
        dof_index: (k,) ids of the design vertices (stuck on a board).
        normals: (n, 3) unit pipe normals at the design vertices (zeros elsewhere).
        arc: (n,) arc parameter of each design vertex's foot point on its centerline, m.
        nodes0: (N, 3) the centerline nodes the DOFs displace (curve; None for vertex).
        node_ids: per curve, the global node ids of its points (curve; None for vertex).
        basis: (N, 3, c) allowed directions per node (curve; None for vertex).
        B: (3k, 3N) design-vertex displacements per DOF displacement (None: a
            "history" model built without a recorded deflation, which cannot step).
        M: the Sobolev metric I + lambda_s L (csc), the Gauss-Newton damping metric.
        smooth: G -> (I + lambda_s L)^-1 G on (N, 3) arrays (Eq. 16).
    """

    dof_index: np.ndarray
    normals: np.ndarray
    arc: np.ndarray
    nodes0: np.ndarray | None
    node_ids: list | None
    basis: np.ndarray | None
    B: object
    M: object
    smooth: Callable

    @property
    def n_dofs(self) -> int:
        """N: rows of the (N, 3) design-DOF arrays (nodes, or design vertices)."""
        return self.dof_index.size if self.nodes0 is None else self.nodes0.shape[0]

    def move(self, delta) -> np.ndarray:
        """Design vertex displacements (k, 3) for DOF displacements ``delta`` (N, 3)."""
        return (self._map() @ np.reshape(delta, -1)).reshape(-1, 3)

    def pullback(self, G) -> np.ndarray:
        """The gradient (N, 3) with respect to the DOFs from one (k, 3) at the design vertices."""
        return (self._map().T @ np.reshape(G, -1)).reshape(-1, 3)

    def project(self, V) -> np.ndarray:
        """``V`` (N, 3) with the components outside each node's basis removed (curve mode)."""
        if self.basis is None:
            return V
        return np.einsum("nij,nkj,nk->ni", self.basis, self.basis, V)

    def _map(self):
        if self.B is None:
            raise ValueError('contact_motion = "history": this design was built without the tangent of a recorded '
                             'deflation, so it cannot step')
        return self.B


def parametrize(scene: MachineScene, x, curve, opts: DesignOptions, tangent=None) -> Parametrization:
    """The :class:`Parametrization` of the deflated state ``x`` (n, 3), m, with contact ids ``curve`` (n,).

    ``tangent``: for ``contact_motion = "history"``, the deflation's
    :func:`~flexmold_jax.machine.history.support_tangent` (n, 3, 3 N_nodes).
    """
    mesh = scene.mesh
    design = np.asarray(curve) >= 0
    dof_index = np.nonzero(design)[0]
    if dof_index.size == 0:
        raise ValueError("the deflated membrane touches no support, so there is nothing to design: the boards "
                         "stand too low for this pressure (raise h0), or the membrane passed through the pipes "
                         "in one load step (lower schedule.step)")
    curves = [s.array for s in scene.supports]
    normals, arc = np.zeros((mesh.n_vertices, 3)), np.zeros(mesh.n_vertices)
    for i, c in enumerate(curves):
        v = np.nonzero(curve == i)[0]
        if v.size:
            arc[v], foot = arc_parameter(c, x[v])
            d = x[v] - foot
            normals[v] = d / np.linalg.norm(d, axis=1, keepdims=True)
    lam = (opts.smoothing * mean_edge_length(mesh.V_rest, mesh.edges)) ** 2
    ab = opts.ablation
    nodes0 = node_ids = basis = None
    if ab.parametrization == "curve":
        nodes0, node_ids, chain = curve_nodes(curves)
        A = _interpolation(curves, node_ids, curve[dof_index], arc[dof_index], nodes0.shape[0])
        L = ring_laplacian(chain, nodes0.shape[0], X=nodes0, units="metric")
        # a board slid along its own tangent is the same pipe: only directions normal to it move it
        basis = normal_bases(nodes0, chain)
        if opts.curve_directions == "normal":
            n = np.asarray(A.T @ normals[dof_index])
            n = np.einsum("nij,nkj,nk->ni", basis, basis, n)  # normal to the tangent
            ok = np.linalg.norm(n, axis=1) > 1e-12
            n[~ok] = basis[~ok, :, 0]  # nodes no vertex touches: the upward normal direction
            basis = (n / np.linalg.norm(n, axis=1, keepdims=True))[:, :, None]
        elif opts.curve_directions == "in_plane":
            basis = in_plane_bases(curves, nodes0, node_ids, basis)
    else:
        edges, _ = design_graph(mesh.edges, design)
        A = sp.identity(dof_index.size, format="csr")
        L = ring_laplacian(edges, dof_index.size, X=x[dof_index], units="metric")
    if ab.contact_motion == "history" and tangent is None:
        B = None  # for ICP and p* only: no steps
    elif ab.contact_motion == "history":
        # the tangent's columns are the supports' own nodes; corner ends merged here are summed
        cols = np.concatenate(node_ids)
        P = sp.kron(sp.csr_matrix((np.ones(cols.size), (np.arange(cols.size), cols)),
                                  shape=(cols.size, nodes0.shape[0])), sp.identity(3))
        B = np.asarray(P.T @ tangent[dof_index].reshape(-1, 3 * cols.size).T).T
    else:
        blocks = contact_follow(normals[dof_index], ab.contact_motion)
        follow = sp.block_diag([sp.csr_array(b) for b in blocks], format="csr")
        B = (follow @ sp.kron(A, sp.identity(3), format="csr")).tocsr()
    M = (sp.identity(L.shape[0]) + lam * L).tocsc()  # the Sobolev metric of Eq. 16
    smooth = smoothing_operator(L, lam) if lam > 0 else (lambda G: G)
    return Parametrization(dof_index, normals, arc, nodes0, node_ids, basis, B, M, smooth)


def design_curves(param: Parametrization, scene: MachineScene, x, curve, nodes, opts: DesignOptions) -> list:
    """The support centerlines (m, 3) of a design state, machine coordinates, m.

    Curve mode: the displaced nodes ``nodes`` (N, 3). Vertex mode: each centerline
    re-fitted as the original plus a smooth displacement implied by its design
    vertices of ``x`` (:func:`~flexmold_jax.design.curves.extract_curve`).
    """
    if opts.ablation.parametrization == "curve":
        return [nodes[ids].copy() for ids in param.node_ids]
    out = []
    for i, s in enumerate(scene.supports):
        v = np.nonzero(curve == i)[0]
        centers = x[v] - scene.contact_radius(i) * param.normals[v]
        out.append(extract_curve(s.array, param.arc[v], centers, opts.ablation.curve_smoothing))
    return out


def contact_follow(normals, model: str) -> np.ndarray:
    """(k, 3, 3) maps from a board's displacement to the displacement of each of k stuck vertices.

    Args:
        normals: (k, 3) unit pipe normals at the vertices.
        model: ``Ablations.contact_motion``: "rigid" (identity), "normal" (n n^T) or
            "hybrid" (e_y e_y^T + n n^T (I - e_y e_y^T): the vertical part is carried, the
            horizontal part moves the vertex along its normal only).
    """
    if model not in FOLLOW_MODELS:
        raise ValueError(f"contact_motion models of contact_follow are {FOLLOW_MODELS}, found {model!r}")
    n = np.asarray(normals, dtype=float)
    if model == "rigid":
        return np.broadcast_to(np.eye(3), (n.shape[0], 3, 3)).copy()
    P = np.einsum("ni,nj->nij", n, n)
    if model == "hybrid":
        P[:, :, 1] = 0.0
        P[:, 1, 1] += 1.0
    return P


def curve_nodes(curves, tol=1e-9):
    """Merge the curves' nodes (coincident corner ends become one node).

    Returns (nodes (N, 3), per-curve global node ids, chain edges (E, 2))."""
    nodes, ids, edges = [], [], []
    for c in curves:
        idx = []
        for q in np.asarray(c, dtype=float):
            hit = [k for k, r in enumerate(nodes) if np.linalg.norm(r - q) < tol] if len(idx) in (0, len(c) - 1) else []
            if hit:
                idx.append(hit[0])
            else:
                nodes.append(q)
                idx.append(len(nodes) - 1)
        ids.append(np.asarray(idx))
        edges += list(zip(idx[:-1], idx[1:]))
    return np.asarray(nodes), ids, np.asarray(edges)


def normal_bases(nodes, chain) -> np.ndarray:
    """(N, 3, 2) orthonormal bases of the planes normal to the curve tangents at the nodes."""
    T = np.zeros_like(nodes)
    for a, b in chain:
        d = nodes[b] - nodes[a]
        d /= np.linalg.norm(d)
        T[a] += d
        T[b] += d
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    up = np.where(np.abs(T[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    b1 = up - np.sum(up * T, axis=1, keepdims=True) * T
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return np.stack([b1, np.cross(T, b1)], axis=2)


def plane_fit(P):
    """Best-fit (least-squares) plane of points P (m, 3): (centroid (3,), unit normal (3,))."""
    P = np.asarray(P, dtype=float)
    o = P.mean(0)
    return o, np.linalg.svd(P - o)[2][-1]


def in_plane_bases(curves, nodes, node_ids, normal_bases) -> np.ndarray:
    """(N, 3, 1): per node, the direction normal to its centerline within its board's best-fit plane
    (from the first of ``normal_bases`` (N, 3, 2)); at a node two boards share, their planes'
    common line. Oriented upward."""
    planes = [plane_fit(c)[1] for c in curves]
    owners = [[] for _ in range(nodes.shape[0])]
    for k, ids in enumerate(node_ids):
        for i in ids:
            owners[i].append(k)
    out = np.zeros((nodes.shape[0], 3))
    for i, own in enumerate(owners):
        if len(own) >= 2:
            d = np.cross(planes[own[0]], planes[own[1]])
        else:
            n = planes[own[0]]
            d = normal_bases[i, :, 0] - (normal_bases[i, :, 0] @ n) * n
        d /= np.linalg.norm(d)
        out[i] = d if d[1] >= 0 else -d
    return out[:, :, None]


def _interpolation(curves, node_ids, which, arc, n_nodes):
    """(k, N) sparse map from node displacements to design-vertex displacements (linear in arc length)."""
    rows, cols, vals = [], [], []
    for i, c in enumerate(curves):
        r = np.nonzero(which == i)[0]
        s_nodes = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        j = np.clip(np.searchsorted(s_nodes, arc[r], side="right") - 1, 0, len(c) - 2)
        w = (arc[r] - s_nodes[j]) / (s_nodes[j + 1] - s_nodes[j])
        rows += [r, r]
        cols += [node_ids[i][j], node_ids[i][j + 1]]
        vals += [1 - w, w]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(which.size, n_nodes))
