"""Closest points and the proximity objective D (Eq. 1, 8, 13)."""
import jax
import jax.numpy as jnp
import numpy as np

import flexmold_jax as fm
from flexmold_jax.design import closest_points, point_to_plane, point_to_point
from flexmold_jax.design.objective import closest_point_on_triangles


def test_closest_point_on_triangle_matches_dense_sampling(rng):
    A, B, C = rng.standard_normal((3, 200, 3))
    P = 2 * rng.standard_normal((200, 3))
    bary = closest_point_on_triangles(P, A, B, C)
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(1), 1.0)
    q = bary[:, :1] * A + bary[:, 1:2] * B + bary[:, 2:] * C
    d = np.linalg.norm(q - P, axis=1)
    s = np.linspace(0, 1, 61)
    u, v = [a.ravel() for a in np.meshgrid(s, s)]
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    samples = (A[:, None] * (1 - u - v)[None, :, None] + B[:, None] * u[None, :, None] + C[:, None] * v[None, :, None])
    d_dense = np.linalg.norm(samples - P[:, None], axis=2).min(1)
    assert np.all(d <= d_dense + 1e-12)  # never worse than any sample
    assert np.all(d >= d_dense - 0.03 * np.linalg.norm(B - A, axis=1).max())


def test_objective_vanishes_on_the_membrane_and_sees_offsets(rng):
    mesh = fm.rectangle(0.2, 0.2, 11, 11)
    x = mesh.V_rest.copy()
    x[:, 1] = 0.3 * (x[:, 0] ** 2 + x[:, 2] ** 2)
    pts = x[~mesh.boundary_vertex][:: 3] + 0.0
    corr = closest_points(x, mesh.F, pts)
    assert float(point_to_plane(x, mesh.F, corr, pts)) < 1e-28
    assert float(point_to_point(x, mesh.F, corr, pts)) < 1e-28
    shift = np.array([0.0, 1e-3, 0.0])
    D = float(point_to_plane(x, mesh.F, closest_points(x, mesh.F, pts + shift), pts, t=shift))
    # each residual is the vertical offset projected on a nearly vertical normal
    assert 0.9 * len(pts) * 1e-6 < D < len(pts) * 1e-6 * (1 + 1e-12)


def test_point_to_plane_gradient_matches_finite_differences(rng):
    mesh = fm.rectangle(0.2, 0.2, 9, 9)
    x = mesh.V_rest + 1e-3 * rng.standard_normal(mesh.V_rest.shape)
    pts = x[::4] + 2e-3 * rng.standard_normal(x[::4].shape)
    corr = closest_points(x, mesh.F, pts)
    f = lambda xx: point_to_plane(xx, mesh.F, corr, pts)
    g = np.asarray(jax.grad(f)(jnp.asarray(x)))
    v = rng.standard_normal(x.shape)
    h = 1e-6
    fd = (float(f(x + h * v)) - float(f(x - h * v))) / (2 * h)
    assert abs(fd - np.sum(g * v)) <= 1e-6 * abs(fd)
