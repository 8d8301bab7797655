"""Laplacian smoothing filter (I + lambda_s L)^-1 of the design update (paper Eq. 16)."""
import numpy as np
import pytest

import flexmold_jax as fm
from flexmold_jax.design.smoothing import (design_graph, mean_edge_length, paper_lambda, ring_laplacian,
                                           smoothing_matrix, smoothing_operator)


def _cycle(N):
    return np.stack([np.arange(N), (np.arange(N) + 1) % N], axis=1)


def test_operator_matrix_is_spd_and_laplacian_rows_sum_to_zero():
    N = 12
    L = ring_laplacian(_cycle(N), N)
    assert np.allclose(L.toarray(), L.toarray().T)
    assert np.allclose(L @ np.ones(N), 0.0)
    assert np.allclose(L.diagonal(), 2.0)
    A = smoothing_matrix(L, 0.7).toarray()
    assert np.allclose(A, A.T) and np.linalg.eigvalsh(A).min() > 0


def test_constant_passes_unchanged():
    N = 20
    S = smoothing_operator(ring_laplacian(_cycle(N), N), 3.0)
    assert np.allclose(S(np.full(N, 2.5)), 2.5, rtol=0, atol=1e-13)
    c = np.tile([1.0, -2.0, 0.5], (N, 1))
    assert np.allclose(S(c), c, rtol=0, atol=1e-13)


def test_fourier_modes_on_a_cycle_are_damped_by_the_closed_form():
    N, lam = 32, 0.8
    S = smoothing_operator(ring_laplacian(_cycle(N), N), lam)
    j = np.arange(N)
    damp = []
    for k in [0, 1, 2, 5, 8, 13, N // 2]:
        mode = np.cos(2 * np.pi * k * j / N + 0.3)
        factor = 1.0 / (1.0 + lam * (2 - 2 * np.cos(2 * np.pi * k / N)))
        assert np.allclose(S(mode), factor * mode, rtol=0, atol=1e-13)
        damp.append(factor)
    assert np.all(np.diff(damp) < 0)  # higher frequency, stronger damping
    assert np.argmin(damp) == len(damp) - 1  # k = N/2 is damped most
    # columns of an (N, 3) array are filtered independently
    V = np.stack([np.cos(2 * np.pi * j / N), np.sin(4 * np.pi * j / N), np.ones(N)], 1)
    out = S(V)
    assert np.allclose(out[:, 0], V[:, 0] / (1 + lam * (2 - 2 * np.cos(2 * np.pi / N))))
    assert np.allclose(out[:, 2], 1.0)


def test_design_graph_and_metric_units():
    mesh = fm.rectangle(0.2, 0.1, 5, 3)
    mask = mesh.boundary_vertex
    edges_d, index = design_graph(mesh.edges, mask)
    assert np.array_equal(index, np.flatnonzero(mask))
    assert edges_d.min() >= 0 and edges_d.max() < index.size
    # every re-indexed edge is a mesh edge between design vertices, and all of them are there
    glob = {tuple(sorted(e)) for e in index[edges_d]}
    want = {tuple(e) for e in mesh.edges if mask[e[0]] and mask[e[1]]}
    assert glob == want
    # graph Laplacian of the design graph: degree on the diagonal, -1 per edge
    L = ring_laplacian(edges_d, index.size).toarray()
    deg = np.bincount(edges_d.ravel(), minlength=index.size)
    assert np.allclose(np.diag(L), deg) and np.isclose(L.sum(), 0.0)
    assert np.all(L[edges_d[:, 0], edges_d[:, 1]] == -1.0)
    # metric weights 1/|e|^2
    X = mesh.V_rest[index]
    length = np.linalg.norm(X[edges_d[:, 0]] - X[edges_d[:, 1]], axis=1)
    Lm = ring_laplacian(edges_d, index.size, X=X, units="metric").toarray()
    assert np.allclose(Lm[edges_d[:, 0], edges_d[:, 1]], -1 / length**2)
    assert np.allclose(Lm @ np.ones(index.size), 0.0)
    assert np.isclose(mean_edge_length(X, edges_d), length.mean())


def test_metric_units_match_graph_units_on_a_uniform_ring():
    N = 16
    phi = 2 * np.pi * np.arange(N) / N
    X = 0.3 * np.stack([np.cos(phi), np.zeros(N), np.sin(phi)], 1)  # regular polygon, m
    h = mean_edge_length(X, _cycle(N))
    assert np.isclose(h, 2 * 0.3 * np.sin(np.pi / N))
    L, Lm = ring_laplacian(_cycle(N), N), ring_laplacian(_cycle(N), N, X=X, units="metric")
    assert np.allclose(Lm.toarray(), L.toarray() / h**2)
    assert np.isclose(paper_lambda(X, _cycle(N)), h)
    # metric lam = k h^2 gives the graph filter of strength k; the paper's k is h
    v = np.random.default_rng(0).standard_normal((N, 3))
    assert np.allclose(smoothing_operator(Lm, paper_lambda(X, _cycle(N), units="metric"))(v),
                       smoothing_operator(L, h)(v), rtol=0, atol=1e-13)


def test_bad_input_raises():
    with pytest.raises(ValueError):
        ring_laplacian(np.array([[0, 5]]), 3)
    with pytest.raises(ValueError):
        ring_laplacian(_cycle(4), 4, units="metric")
    with pytest.raises(ValueError):
        smoothing_operator(ring_laplacian(_cycle(4), 4), -1.0)
    with pytest.raises(ValueError):
        smoothing_operator(ring_laplacian(_cycle(4), 4), 1.0)(np.ones(5))
