"""Laplacian smoothing of the design update (paper Eq. 16, after Nicolet et al. 2021).

The global step moves the design vertices by ``x_d <- x_d - eta (I + lambda_s L)^-1 dx_d``,
where ``L`` is a Laplacian of the graph of design vertices (mesh edges with both
ends in the design set). The filter damps a mode of L-eigenvalue ``mu`` by
``1 / (1 + lambda_s mu)``: constants pass unchanged (``L 1 = 0``), high
frequencies are damped most.

Units of ``lambda_s`` depend on the weights of ``L`` (``units`` of
:func:`ring_laplacian`):

* ``"graph"`` (the paper's choice): uniform weights, ``L = D - A`` is
  dimensionless and so is ``lambda_s``. The paper sets ``lambda_s`` to the mean
  edge length of the membrane mesh, i.e. the number of metres used as a pure
  number (:func:`paper_lambda`); the strength of the filter therefore depends on
  the mesh resolution and on the choice of metres.
* ``"metric"``: weights ``1 / |e|^2`` (no cotangents), so ``L`` is in 1/m^2 and
  ``lambda_s`` in m^2. On a uniform mesh of edge ``h`` this is the graph
  Laplacian divided by ``h^2``, so ``lambda_s = k h^2`` reproduces the graph filter
  of strength ``k``.

Host-side numpy/scipy: the system is small and factorised once.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import laplacian
from scipy.sparse.linalg import splu

__all__ = ["ring_laplacian", "design_graph", "smoothing_matrix", "smoothing_operator", "mean_edge_length",
           "paper_lambda"]


def _check_edges(edges, n):
    e = np.asarray(edges)
    if e.ndim != 2 or e.shape[1] != 2 or (e.size and (e.min() < 0 or e.max() >= n)):
        raise ValueError(f"edges must be (E, 2) indices into {n} vertices, found shape {e.shape}")
    if np.any(e[:, 0] == e[:, 1]):
        raise ValueError("edges must not be self-loops")
    return e.astype(np.int64)


def mean_edge_length(X, edges) -> float:
    """Mean length of the (E, 2) edges of positions X (n, 3), m."""
    X = np.asarray(X, dtype=np.float64)
    e = _check_edges(edges, X.shape[0])
    if e.shape[0] == 0:
        raise ValueError("no edges")
    return float(np.linalg.norm(X[e[:, 0]] - X[e[:, 1]], axis=1).mean())


def ring_laplacian(edges, n: int, *, X=None, units: str = "graph") -> sp.csr_matrix:
    """Graph Laplacian ``L = D - A`` (n, n) csr of n vertices joined by (E, 2) edges.

    Args:
        edges: (E, 2) vertex index pairs (each undirected edge once).
        n: number of vertices.
        X: (n, 3) positions, m; needed for ``units="metric"``.
        units: ``"graph"``: weight 1 per edge, L dimensionless; ``"metric"``: weight
            ``1 / |e|^2``, L in 1/m^2 (see the module docstring).
    """
    e = _check_edges(edges, n)
    if units == "graph":
        w = np.ones(e.shape[0])
    elif units == "metric":
        if X is None:
            raise ValueError("units='metric' needs the positions X")
        X = np.asarray(X, dtype=np.float64)
        if X.shape != (n, 3):
            raise ValueError(f"X must have shape ({n}, 3), found {X.shape}")
        length = np.linalg.norm(X[e[:, 0]] - X[e[:, 1]], axis=1)
        if not np.all(length > 0):
            raise ValueError("metric weights need edges of positive length")
        w = 1.0 / length**2
    else:
        raise ValueError(f"units must be 'graph' or 'metric', found {units!r}")
    A = sp.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    return laplacian(A, use_out_degree=True).tocsr()  # degrees as row sums, D = diag(A 1)


def design_graph(mesh_edges, design_mask):
    """Edges among the design vertices, in design numbering.

    Args:
        mesh_edges: (E, 2) edges of the membrane mesh (global indices).
        design_mask: (n,) bool, True for the design vertices x_d.

    Returns:
        ``(edges_d, index)``: (E_d, 2) edges with both ends design vertices, numbered
        0..n_d-1 in the order of ``index``; (n_d,) global indices of the design vertices.
    """
    mask = np.asarray(design_mask, dtype=bool)
    if mask.ndim != 1:
        raise ValueError(f"design_mask must be (n,), found shape {mask.shape}")
    e = _check_edges(mesh_edges, mask.size)
    index = np.flatnonzero(mask)
    local = np.full(mask.size, -1, dtype=np.int64)
    local[index] = np.arange(index.size)
    keep = mask[e[:, 0]] & mask[e[:, 1]]
    return local[e[keep]], index


def smoothing_matrix(L, lam: float) -> sp.csc_matrix:
    """The (n, n) matrix ``I + lam L`` (csc), lam in the units of 1/L (see module docstring)."""
    L = sp.csc_matrix(L)
    if L.shape[0] != L.shape[1]:
        raise ValueError(f"L must be square, found {L.shape}")
    if not (np.isfinite(lam) and lam >= 0):
        raise ValueError(f"lam must be finite and >= 0, found {lam}")
    return (sp.identity(L.shape[0], format="csc") + lam * L).tocsc()


def smoothing_operator(L, lam: float) -> Callable[[np.ndarray], np.ndarray]:
    """The filter ``v -> (I + lam L)^-1 v`` (Eq. 16), factorised once (sparse LU).

    Args:
        L: (n_d, n_d) Laplacian from :func:`ring_laplacian`.
        lam: lambda_s, dimensionless for a graph Laplacian, m^2 for a metric one.

    Returns:
        A function of an (n_d,) or (n_d, 3) array returning an array of the same shape.
    """
    A = smoothing_matrix(L, lam)
    lu = splu(A)
    n = A.shape[0]

    def apply(v):
        v = np.asarray(v, dtype=np.float64)
        if v.shape[0] != n or v.ndim not in (1, 2):
            raise ValueError(f"expected an ({n},) or ({n}, c) array, found {v.shape}")
        return lu.solve(v)

    return apply


def paper_lambda(X, edges, *, units: str = "graph") -> float:
    """The paper's lambda_s: the mean edge length h (m, used as a pure number) for a graph
    Laplacian; ``h * h^2`` (m^2, the same filter on a uniform mesh) for a metric one."""
    h = mean_edge_length(X, edges)
    if units == "graph":
        return h
    if units == "metric":
        return h * h**2
    raise ValueError(f"units must be 'graph' or 'metric', found {units!r}")
