"""Weingarten fit (paper Sec. 4.2, 5.2): closed-form k|k|, exact Weingarten targets, bounds, rigid motion, options."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from flexmold_jax import panels
from flexmold_jax.geometry import BSplineSurface, clamped_knots, lsq_surface
from flexmold_jax.design import WeingartenFit, WeingartenOptions, k_abs_k, relation_residual, weingarten_fit

HALF = 0.1025  # m, half panel width


def _grid(n=25):
    g = np.linspace(0, 1, n)
    return np.meshgrid(g, g, indexing="ij")


def _height_field(f, n_ctrl=8, n=41, x0=0.0):
    """B-spline (degree 4) of y = f(x, z) over the 205 mm square, u along x, v along -z (normal +y)."""
    U, V = _grid(n)
    x, z = -HALF + 2 * HALF * U, HALF - 2 * HALF * V
    P = np.stack([x, f(x + x0, z), z], -1).reshape(-1, 3)
    knots = tuple(clamped_knots(n_ctrl, 4) for _ in range(2))
    return lsq_surface(P, np.stack([U.ravel(), V.ravel()], 1), knots, (4, 4))


# --- k|k| -----------------------------------------------------------------------


def test_k_abs_k_matches_principal_curvatures(rng):
    k1, k2 = rng.uniform(-5, 5, (2, 400))
    keep = np.abs(k1 - k2) > 1e-3  # away from umbilics
    H, K = 0.5 * (k1 + k2), k1 * k2
    expected = k1 * np.abs(k1) + k2 * np.abs(k2)
    np.testing.assert_allclose(np.asarray(k_abs_k(H, K))[keep], expected[keep], rtol=1e-12, atol=1e-12)
    # on a surface with both signs of K: against the shape-operator principal curvatures
    s = panels.get("TP4").surface
    U, V = _grid(33)
    p1, p2, _, _ = (np.asarray(a) for a in s.principal(U, V))
    Hs, Ks = s.curvature(U, V)
    sel = np.abs(p1 - p2) > 1e-3
    np.testing.assert_allclose(np.asarray(k_abs_k(Hs, Ks))[sel], (p1 * np.abs(p1) + p2 * np.abs(p2))[sel], rtol=1e-9, atol=1e-9)


def test_k_abs_k_gradient_finite_at_umbilics():
    grad = jax.grad(lambda hk: k_abs_k(hk[0], hk[1]))
    for H, K in [(2.0, 4.0), (-1.5, 2.25), (0.0, 0.0), (1.0, 0.0)]:
        g = np.asarray(grad(jnp.array([H, K])))
        assert np.all(np.isfinite(g)), (H, K, g)
        # d/dH, d/dK of sign(H)(4H^2 - 2K) (K >= 0 branch): 8|H|, -2 sign(H)
        np.testing.assert_allclose(g, [8 * abs(H), -2 * np.sign(H)], atol=1e-12)
    # pieces agree at K = 0 (value and gradient) from both sides
    for H in (0.7, -0.7):
        a, b = (np.asarray(grad(jnp.array([H, K]))) for K in (1e-14, -1e-14))
        np.testing.assert_allclose(a, b, atol=1e-6)
    # through a sphere (umbilic everywhere): gradient w.r.t. the control points
    s = _height_field(lambda x, z: 0.5 - np.sqrt(0.25 - x**2 - z**2))
    U, V = _grid(9)

    def total(cp):
        H, K = BSplineSurface(cp, s.degree, s.knots).curvature(U, V)
        return jnp.sum(k_abs_k(H, K))

    assert np.all(np.isfinite(np.asarray(jax.grad(total)(s.control_points))))


# --- exact Weingarten targets -----------------------------------------------------


def test_sphere_cap_satisfies_relation():
    rho = 0.5
    fit = weingarten_fit(_height_field(lambda x, z: rho - np.sqrt(rho**2 - x**2 - z**2)))
    assert isinstance(fit, WeingartenFit) and fit.status == "converged"
    assert fit.rms_relation < 1e-4 and fit.max_relation < 5e-4
    # k1 = k2 = 1/rho: lambda 2/rho^2 + mu 2/rho + p = 0 (relative to |p|)
    assert abs(fit.lam * 2 / rho**2 + fit.mu * 2 / rho + fit.p) < 1e-3 * abs(fit.p)
    assert fit.max_distance < 2e-6  # the sphere is already a Weingarten surface: left in place
    H, K = fit.surface.curvature(*_grid(11))
    np.testing.assert_allclose(np.asarray(H), 1 / rho, rtol=1e-3)
    np.testing.assert_allclose(np.asarray(K), 1 / rho**2, rtol=2e-3)


def _weingarten_revolution(lam, mu, r0=0.15, kp0=0.3, axis_x=0.3):
    """y = f(r) about a vertical axis at x = -axis_x satisfying Eq. 6 exactly (ODE in the meridian)."""

    def km_of(kp):  # meridian curvature solving lam k|k| + mu k = 1 - lam kp|kp| - mu kp
        q = 1 - lam * kp * abs(kp) - mu * kp
        return np.sign(q) * (-mu + np.sqrt(mu**2 + 4 * lam * abs(q))) / (2 * lam)

    def rhs(r, y):
        fp = y[1]
        return [fp, km_of(fp / (r * np.sqrt(1 + fp**2))) * (1 + fp**2) ** 1.5]

    s0 = kp0 * r0 / np.sqrt(1 - (kp0 * r0) ** 2)
    sol = solve_ivp(rhs, (r0, 0.5), [0.0, s0], rtol=1e-12, atol=1e-14, dense_output=True)
    assert sol.t[-1] > 0.45

    def f(x, z):
        r = np.hypot(x, z).ravel()
        return sol.sol(r)[0].reshape(np.shape(x))

    return f


def test_weingarten_surface_is_left_in_place_and_coefficients_recovered():
    lam, mu = 0.05, 0.15  # m^2, m per unit |p|: rho = lam/mu = 1/3 m; curvatures vary over the panel
    target = _height_field(_weingarten_revolution(lam, mu), n_ctrl=12, x0=0.3)
    U, V = _grid(21)
    assert np.abs(np.asarray(relation_residual(target, lam, mu, -1.0, U, V))).max() < 2e-3  # target is Weingarten
    opts = WeingartenOptions(n_ctrl=(12, 12), relation_samples=(28, 28), closeness_samples=(30, 30), closeness=1e4)
    fit = weingarten_fit(target, opts)
    assert fit.rms_distance < 3e-7 and fit.max_distance < 2e-6
    assert fit.rms_relation < 1e-3
    np.testing.assert_allclose([fit.lam, fit.mu], [lam, mu], rtol=0.02)
    np.testing.assert_allclose(fit.lam / fit.mu, lam / mu, rtol=0.02)
    assert fit.active_bounds == ()


# --- bounds, active constraints, rigid motion ---------------------------------------


@pytest.mark.parametrize("name", ["TP1", "P4"])
def test_bounds_hold_and_active_bounds_reported(name):
    fit = weingarten_fit(panels.get(name))
    assert fit.lam > 0 and fit.mu >= 0 and fit.p < 0
    assert fit.rms_relation < 2e-3 and fit.rms_distance < 5e-4
    assert np.isclose(sum(fit.shares), 1.0)
    assert fit.active_bounds == tuple(n for n, s in zip(("lam", "mu", "p"), fit.shares) if s < fit.options.bound_tol)
    if name == "TP1":  # its curvature data wants lambda < 0 (a least-squares fit on the target): the bound binds
        assert fit.active_bounds == ("lam",)
    else:
        assert fit.active_bounds == ()
    assert fit.compile_s >= 0 and fit.run_s > 0 and fit.iterations >= 1


def test_rigid_motion_moves_the_fit_rigidly():
    s = panels.get("TP3").surface
    Q = Rotation.from_euler("xyz", [0.4, -0.7, 1.1]).as_matrix()
    t = np.array([0.3, -1.2, 2.0])
    moved = BSplineSurface(np.asarray(s.control_points) @ Q.T + t, s.degree, s.knots)
    a, b = weingarten_fit(s), weingarten_fit(moved)
    np.testing.assert_allclose(np.asarray(b.surface.control_points), np.asarray(a.surface.control_points) @ Q.T + t,
                               atol=1e-9)
    np.testing.assert_allclose([b.lam, b.mu, b.rms_distance], [a.lam, a.mu, a.rms_distance], rtol=1e-8, atol=1e-15)
    assert a.iterations == b.iterations


# --- formulations and ablations --------------------------------------------------------


def test_auxiliary_formulation_agrees_with_closed_form():
    closed = weingarten_fit(panels.get("TP1"))
    aux = weingarten_fit(panels.get("TP1"), WeingartenOptions(formulation="aux"))
    assert aux.cost == pytest.approx(closed.cost, rel=1e-2)
    assert aux.rms_distance == pytest.approx(closed.rms_distance, rel=1e-2)
    assert aux.lam > 0 and aux.mu >= 0


def test_ablations():
    none = weingarten_fit(panels.get("TP3"), WeingartenOptions(relation="none"))
    quad = weingarten_fit(panels.get("TP3"))
    assert none.iterations == 0 and none.status == "none"
    assert none.max_distance < 1e-9  # the plain extension reproduces the (polynomial) panel
    assert quad.rms_relation < 1e-2 * none.rms_relation  # ... but is far from a Weingarten surface outside it
    lin = weingarten_fit(panels.get("TP3"), WeingartenOptions(relation="linear"))
    U, V = _grid(21)
    r = np.asarray(relation_residual(lin.surface, lin.lam, lin.mu, lin.p, U, V, relation="linear"))
    assert np.sqrt(np.mean(r**2)) == pytest.approx(lin.rms_relation, rel=0.5)
    assert lin.rms_relation < 1e-3 and lin.rms_distance < 5e-4


def test_input_validation():
    with pytest.raises(ValueError, match="relation"):
        WeingartenOptions(relation="cubic")
    with pytest.raises(ValueError, match="formulation"):
        WeingartenOptions(formulation="explicit")
    with pytest.raises(ValueError, match="fairness"):
        WeingartenOptions(fairness=-1.0)
    with pytest.raises(ValueError, match="n_ctrl"):
        WeingartenOptions(n_ctrl=(4, 8))
    with pytest.raises(ValueError, match="panel"):
        weingarten_fit(np.zeros((8, 8, 3)))
    with pytest.raises(ValueError, match="options"):
        weingarten_fit(panels.get("TP1"), dict(relation="linear"))
    flipped = panels.get("TP1").surface
    flipped = BSplineSurface(np.asarray(flipped.control_points)[:, ::-1], flipped.degree, flipped.knots)  # normal down
    with pytest.raises(ValueError, match="H > 0"):
        weingarten_fit(flipped)
    assert dataclasses.replace(WeingartenOptions(), n_ctrl=9).n_ctrl == (9, 9)


@pytest.mark.parametrize("shape, f, answer", [
    ("dome", lambda x, z: -2.0 * (x**2 + z**2), "dome"),
    ("plane", lambda x, z: 0.01 * x - 0.02 * z, "flat"),
    ("elongated dome", lambda x, z: -3.0 * x**2 - 0.5 * z**2, "dome"),
])
def test_a_shape_no_suction_makes_is_refused_before_the_fit_is_built(shape, f, answer, monkeypatch):
    """H <= 0 everywhere (a dome) or H = 0 (a plane): a membrane in tension under suction sags wherever it
    is free, so no Weingarten surface of the machine exists; the refusal comes before any fit is set up."""
    from flexmold_jax.design import weingarten as W

    surface = _height_field(f)
    assert answer in W.shape_problem(surface)

    def not_reached(*args):
        raise AssertionError("the fit was set up for a shape the machine cannot make")

    monkeypatch.setattr(W, "_prepare", not_reached)
    with pytest.raises(ValueError, match=answer):
        weingarten_fit(surface)


def test_every_library_panel_passes_the_shape_check():
    from flexmold_jax.design.weingarten import shape_problem

    assert {n: shape_problem(panels.get(n).surface) for n in panels.names()} == dict.fromkeys(panels.names())
