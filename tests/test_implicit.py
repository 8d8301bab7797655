"""Implicit derivatives of the equilibrium against central finite differences.

Every derivative is compared with a step sweep of central differences of full
re-solves (the best step is taken), and reverse mode with forward mode.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sparsax

import flexmold_jax as fm
from flexmold_jax.design import closest_points, point_to_plane
from flexmold_jax.solve import EquilibriumError, design_dofs, sensitivity_matrix

P0, G0 = -700.0, 9.81
MAT = fm.Material()
TOL = dict(tol=1e-11)


@pytest.fixture(scope="module")
def setup():
    mesh = fm.rectangle(0.12, 0.1, 9, 8)
    pinned = mesh.boundary_vertex.copy()
    base = fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, P0, G0, **TOL)
    # target: a shifted, slightly bent copy of the equilibrium, sampled at interior points
    y = base.x[~pinned][::2] + np.array([0.0, 0.001, 0.0])
    y[:, 1] += 0.5 * y[:, 0] ** 2
    corr = closest_points(base.x, mesh.F, y)
    return mesh, pinned, y, corr


def _D(setup, V_init=None, p=P0, g=G0, mat=MAT, R=None, t=None):
    mesh, pinned, y, corr = setup
    V0 = mesh.V_rest if V_init is None else V_init
    sol = fm.solve_equilibrium(mesh, mat, V0, pinned, p, g, **TOL)
    return point_to_plane(sol.x, mesh.F, corr, y, R, t)


def _fd_best(f, x0, scale, exact):
    """Smallest relative error over a sweep of central-difference steps."""
    errs = []
    for k in range(2, 8):
        h = scale * 10.0 ** (-k / 1.0) * 10
        fd = (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)
        errs.append(abs(fd - exact) / max(abs(exact), 1e-300))
    return min(errs)


@pytest.mark.parametrize("name, scale", [("p", 700.0), ("g", 10.0), ("E", 1.2e6), ("nu", 0.45), ("h", 3e-3)])
def test_scalar_parameter_gradients_match_finite_differences(setup, name, scale):
    base = {"p": P0, "g": G0, "E": MAT.E, "nu": 0.45, "h": MAT.h}

    def f(v):
        kw = dict(base, **{name: v})
        mat = fm.Material(E=kw["E"], nu=kw["nu"], h=kw["h"], rho=MAT.rho)
        return _D(setup, p=kw["p"], g=kw["g"], mat=mat)

    exact = float(jax.grad(f)(base[name]))
    assert np.isfinite(exact) and exact != 0.0
    assert _fd_best(f, base[name], scale * 1e-2, exact) <= 1e-6


def test_pinned_position_gradient_matches_finite_differences(setup, rng):
    mesh, pinned = setup[0], setup[1]
    V0 = mesh.V_rest.copy()
    grad = np.asarray(jax.grad(lambda V: _D(setup, V_init=V))(jnp.asarray(V0)))
    assert np.all(grad[~pinned] == 0.0), "free rows of V_init are only a starting guess"
    for _ in range(2):
        v = np.zeros_like(V0)
        v[pinned] = rng.standard_normal((pinned.sum(), 3))
        v /= np.linalg.norm(v)
        err = _fd_best(lambda s: _D(setup, V_init=V0 + s * v), 0.0, 1e-3, float(np.sum(grad * v)))
        assert err <= 1e-6


def test_pose_gradient_matches_finite_differences(setup):
    mesh, pinned, y, corr = setup
    sol = fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, P0, G0, **TOL)

    def D_pose(theta):  # rotation about z and x, translation along y (the 3-DOF pose of Sec. 5.4.1)
        a, b, ty = theta[0], theta[1], theta[2]
        Rz = jnp.array([[jnp.cos(a), -jnp.sin(a), 0], [jnp.sin(a), jnp.cos(a), 0], [0, 0, 1.0]])
        Rx = jnp.array([[1.0, 0, 0], [0, jnp.cos(b), -jnp.sin(b)], [0, jnp.sin(b), jnp.cos(b)]])
        return point_to_plane(sol.x, mesh.F, corr, y, Rz @ Rx, jnp.array([0.0, ty, 0.0]))

    th = jnp.array([0.01, -0.02, 0.001])
    grad = np.asarray(jax.grad(D_pose)(th))
    for i in range(3):
        e = np.eye(3)[i]
        assert _fd_best(lambda s: D_pose(th + s * e), 0.0, 1e-2, grad[i]) <= 1e-6


def test_jvp_matches_finite_differences_and_vjp(setup, rng):
    mesh, pinned = setup[0], setup[1]
    V0 = jnp.asarray(mesh.V_rest)

    def x_of(V, p):
        return fm.solve_equilibrium(mesh, MAT, V, pinned, p, G0, **TOL).x.reshape(-1)

    dV = np.zeros_like(mesh.V_rest)
    dV[pinned, 1] = rng.standard_normal(pinned.sum())
    dV = jnp.asarray(dV * 1e-3)
    dp = 5.0
    x, jvp = jax.jvp(x_of, (V0, P0), (dV, dp))
    best = min(np.linalg.norm((x_of(V0 + h * dV, P0 + h * dp) - x_of(V0 - h * dV, P0 - h * dp)) / (2 * h) - jvp)
               for h in (1e-2, 1e-3, 1e-4, 1e-5)) / np.linalg.norm(jvp)
    assert best <= 1e-6
    u = jnp.asarray(rng.standard_normal(x.shape))
    _, vjp = jax.vjp(x_of, V0, P0)
    cV, cp = vjp(u)
    lhs = float(jnp.sum(cV * dV) + cp * dp)
    rhs = float(jnp.dot(u, jvp))
    assert abs(lhs - rhs) <= 1e-10 * abs(rhs)


def test_factorisation_is_computed_once_and_reused(setup):
    mesh, pinned = setup[0], setup[1]
    sparsax.clear_cache()  # an earlier test may have left this very factor cached
    c0 = sparsax.factorization_count()
    sol_holder = {}

    def x_of(p):
        sol = fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p, G0, **TOL)
        sol_holder["s"] = sol
        return sol.x.reshape(-1)

    J = jax.jacrev(x_of)(P0)  # 3n cotangents, all through one factor
    sol = sol_holder["s"]
    # the backward pass factors the Hessian at the solution once (Newton's own count is CHOLMOD's too)
    backward = sparsax.factorization_count() - c0 - sol.stats["factorizations"]
    assert sol.stable is True
    assert backward == 1, (backward, sol.stats)
    c1 = sparsax.factorization_count()
    S = sensitivity_matrix(sol)  # many right-hand sides, same factor
    assert sparsax.factorization_count() == c1
    assert np.all(np.isfinite(J)) and np.all(np.isfinite(S))


def test_sensitivity_matrix_matches_one_adjoint_gradient(setup):
    mesh, pinned, y, corr = setup
    sol = fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, P0, G0, check_stability=True, **TOL)
    S = sensitivity_matrix(sol)
    d = design_dofs(pinned)
    free = np.nonzero(~np.repeat(pinned, 3))[0]
    dDdx = np.asarray(jax.grad(lambda x: point_to_plane(x, mesh.F, corr, y))(jnp.asarray(sol.x.reshape(-1))))
    via_S = dDdx[d] + S.T @ dDdx[free]
    adj = np.asarray(jax.grad(lambda V: _D(setup, V_init=V))(jnp.asarray(mesh.V_rest))).reshape(-1)[d]
    assert np.linalg.norm(via_S - adj) <= 1e-9 * np.linalg.norm(adj)


def test_gradient_respects_point_symmetry():
    # The regular mesh is invariant under the half turn (x, z) -> (-x, -z).
    mesh = fm.rectangle(0.1, 0.1, 9, 9)
    pinned = mesh.boundary_vertex
    mirror = mesh.n_vertices - 1 - np.arange(mesh.n_vertices)  # index of the half-turn image

    def D(V):
        return jnp.sum(fm.solve_equilibrium(mesh, MAT, V, pinned, P0, G0, **TOL).x[:, 1] ** 2)

    g = np.asarray(jax.grad(D)(jnp.asarray(mesh.V_rest)))
    assert np.all(np.isfinite(g))
    image = g[mirror] * np.array([-1.0, 1.0, -1.0])
    assert np.abs(g - image).max() <= 1e-9 * np.abs(g).max()


def test_gradient_at_flat_state_is_finite_and_correct():
    mesh = fm.rectangle(0.1, 0.1, 7, 7)
    pinned = mesh.boundary_vertex

    def D(p):
        return jnp.sum(fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p, 0.0, **TOL).x[:, 1])

    gr = float(jax.grad(D)(0.0))  # at p = 0 the equilibrium is the flat rest state
    assert np.isfinite(gr) and gr > 0  # more pressure lifts the +y sheet
    assert _fd_best(D, 0.0, 1.0, gr) <= 1e-5  # flat start: the response is cubic in p, FD is noisier


def test_derivative_of_unconverged_solve_raises(setup):
    mesh, pinned = setup[0], setup[1]
    with pytest.raises(EquilibriumError, match="MAX_ITERATIONS"):
        jax.grad(lambda p: jnp.sum(fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p, G0, max_iter=1,
                                                        ramp="none").x))(P0)


def test_solve_inside_jit_gives_a_clear_error(setup):
    mesh, pinned = setup[0], setup[1]
    with pytest.raises(TypeError, match="outside"):
        jax.jit(lambda p: fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p, G0).x)(P0)


def test_repeated_gradients_do_not_recompile(setup):
    import logging
    mesh, pinned = setup[0], setup[1]
    f = lambda p: jnp.sum(fm.solve_equilibrium(mesh, MAT, mesh.V_rest, pinned, p, G0).x[:, 1] ** 2)
    jax.grad(f)(P0)
    messages = []

    class Collect(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    handler = Collect()
    logging.getLogger("jax").addHandler(handler)
    try:
        with jax.log_compiles(True):
            jax.grad(f)(P0 + 50.0)
    finally:
        logging.getLogger("jax").removeHandler(handler)
    assert not [m for m in messages if "ompil" in m], messages[:5]


def test_unstable_equilibrium_is_reported_and_differentiated_by_lu():
    # A flat sheet whose pinned boundary is pushed inward by 2 %: the uniformly
    # compressed flat state is an equilibrium (zero gradient by symmetry, p = g = 0)
    # but an unstable one (it would buckle), so the exact Hessian is indefinite.
    mesh = fm.rectangle(0.1, 0.1, 9, 9)
    pinned = mesh.boundary_vertex
    V0 = mesh.V_rest * np.array([0.98, 1.0, 0.98])
    bend_off = dict(bending=False)
    sol = fm.solve_equilibrium(mesh, MAT, V0, pinned, 0.0, 0.0, check_stability=True, **bend_off)
    assert sol.converged and sol.iterations == 0 and sol.stable is False
    assert "UNSTABLE" in sol.summary()
    # the tangent solves H_ff dx_f = -H_fp dx_p with the indefinite H_ff (LU): check against dense numpy
    dV = np.zeros_like(V0)
    dV[pinned, 1] = np.linspace(-1.0, 1.0, pinned.sum()) * 1e-4
    x_of = lambda V: fm.solve_equilibrium(mesh, MAT, V, pinned, 0.0, 0.0, **bend_off).x.reshape(-1)
    _, jvp = jax.jvp(x_of, (jnp.asarray(V0),), (jnp.asarray(dV),))
    H = fm.energy_hessian(mesh, MAT, V0, 0.0, 0.0, bending=False).toarray()
    free, pin = ~np.repeat(pinned, 3), np.repeat(pinned, 3)
    assert np.linalg.eigvalsh(H[np.ix_(free, free)]).min() < 0
    dx_free = np.linalg.solve(H[np.ix_(free, free)], -H[np.ix_(free, pin)] @ dV.reshape(-1)[pin])
    assert np.abs(np.asarray(jvp)[free] - dx_free).max() <= 1e-9 * np.abs(dx_free).max()
