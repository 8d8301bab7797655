"""Discretisation convergence of the dome (S_P1 series): centre deflection converges at second order.

Solves the reference dome setup (0.3 m square, boundary pinned, p = -1000 Pa, gravity)
at n = 21, 41, 81 with our solver and checks that successive changes of the centre
deflection shrink by about 4x per halving of the spacing (order 2).
"""
import numpy as np

from flexmold_jax import Material, rectangle, solve_equilibrium


def _centre_y(n):
    mesh = rectangle(0.3, 0.3, n, n)
    sol = solve_equilibrium(mesh, Material(), mesh.V_rest, mesh.boundary_vertex, p=-1000.0, g=9.81)
    assert sol.converged
    return sol.x[(n // 2) * n + n // 2, 1]


def test_dome_centre_deflection_converges_at_second_order():
    y = np.array([_centre_y(n) for n in (21, 41, 81)])
    d1, d2 = y[1] - y[0], y[2] - y[1]
    ratio = d1 / d2
    order = np.log2(ratio)
    print(f"centre deflections {y}, ratio of successive changes {ratio:.3f}, observed order {order:.2f}")
    assert abs(d2) < abs(d1) < 2e-3 * abs(y[0])  # changes below 0.2 % of the deflection
    assert 1.7 < order < 2.3
