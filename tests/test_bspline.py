"""B-splines, curvature and fitting against closed forms and independent implementations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import flexmold_jax  # noqa: F401  (float64)
from flexmold_jax.geometry import curvature
from flexmold_jax.geometry import (
    BSplineCurve,
    BSplineSurface,
    basis_functions,
    basis_matrices,
    clamped_knots,
    extend_surface,
    fit_curve,
    fit_surface,
    lsq_surface,
    triangulate,
)

# --- helpers -------------------------------------------------------------------------


def graph_samples(f, x_range, z_range, n=25):
    """Samples of y = f(x, z) and their parameters: u ~ x, v ~ -z (normal +y)."""
    U, V = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    x = x_range[0] + U * (x_range[1] - x_range[0])
    z = z_range[1] - V * (z_range[1] - z_range[0])
    pts = np.stack([x, f(x, z), z], -1).reshape(-1, 3)
    return pts, np.stack([U.ravel(), V.ravel()], 1)


def graph_curvature(fx, fz, fxx, fxz, fzz):
    """Closed-form H, K of a height field y = f(x, z) with upward normal."""
    w = 1 + fx**2 + fz**2
    H = ((1 + fz**2) * fxx - 2 * fx * fz * fxz + (1 + fx**2) * fzz) / (2 * w**1.5)
    return H, (fxx * fzz - fxz**2) / w**2


def graph_normal(fx, fz):
    n = np.stack([-fx, np.ones_like(fx), -fz], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


# y = cubic polynomial (degree <= 3 in each variable): exactly a bicubic B-spline
C = dict(a=2.1, b=-0.7, c=0.9, d=3.0, e=-1.5, g=0.8, h=1.2)


def cubic(x, z):
    a, b, c, d, e, g, h = C.values()
    f = a * x**2 + b * z**2 + c * x * z + d * x**3 + e * x**2 * z + g * z**3 + h * x * z**2
    fx = 2 * a * x + c * z + 3 * d * x**2 + 2 * e * x * z + h * z**2
    fz = 2 * b * z + c * x + e * x**2 + 3 * g * z**2 + 2 * h * x * z
    fxx = 2 * a + 6 * d * x + 2 * e * z
    fxz = c + 2 * e * x + 2 * h * z
    fzz = 2 * b + 6 * g * z + 2 * h * x
    return f, fx, fz, fxx, fxz, fzz


XR, ZR = (-0.1, 0.12), (-0.09, 0.11)
KNOTS = ((0, 0, 0, 0, 0.3, 0.55, 1, 1, 1, 1), (0, 0, 0, 0, 0.4, 0.4, 1, 1, 1, 1))


@pytest.fixture(scope="module")
def cubic_surface():
    pts, uv = graph_samples(lambda x, z: cubic(x, z)[0], XR, ZR)
    return lsq_surface(pts, uv, KNOTS, (3, 3))


# --- basis ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "knots, degree",
    [(KNOTS[0], 3), (KNOTS[1], 3), ((0, 0, 0.3, 1, 1), 1), ((0,) * 5 + (0.2, 0.7) + (1,) * 5, 4)],
)
def test_basis_matches_scipy_and_partition_of_unity(knots, degree):
    u = np.r_[np.linspace(-0.1, 1.1, 61), knots]  # includes knots and extrapolation
    ref = basis_matrices(knots, degree, u, 3)
    span, ders = basis_functions(knots, degree, u, 3)
    dense = np.zeros((4, len(u), len(knots) - degree - 1))
    for j in range(degree + 1):
        dense[:, np.arange(len(u)), np.asarray(span) - degree + j] = ders[:, :, j]
    for k in range(4):
        np.testing.assert_allclose(dense[k], ref[k], atol=1e-12 * max(1.0, np.abs(ref[k]).max()))
    np.testing.assert_allclose(dense[0].sum(1), 1.0, atol=1e-13)


# --- exact polynomial surfaces -------------------------------------------------------


def test_polynomial_height_field_positions_derivatives_curvature(cubic_surface):
    s = cubic_surface
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 1, (2, 50))
    Lx, Lz = XR[1] - XR[0], ZR[1] - ZR[0]
    x, z = XR[0] + u * Lx, ZR[1] - v * Lz
    f, fx, fz, fxx, fxz, fzz = cubic(x, z)
    o, one = np.zeros_like(x), np.ones_like(x)
    expected = {
        (0, 0): np.stack([x, f, z], -1),
        (1, 0): Lx * np.stack([one, fx, o], -1),
        (0, 1): -Lz * np.stack([o, fz, one], -1),
        (2, 0): Lx**2 * np.stack([o, fxx, o], -1),
        (1, 1): -Lx * Lz * np.stack([o, fxz, o], -1),
        (0, 2): Lz**2 * np.stack([o, fzz, o], -1),
    }
    d = s.derivatives(u, v, 2)
    for key, val in expected.items():
        np.testing.assert_allclose(d[key], val, atol=1e-10, err_msg=str(key))
    np.testing.assert_allclose(s(u, v), expected[(0, 0)], atol=1e-12)
    H_ref, K_ref = graph_curvature(fx, fz, fxx, fxz, fzz)
    H, K = s.curvature(u, v)
    np.testing.assert_allclose(H, H_ref, atol=1e-10)
    np.testing.assert_allclose(K, K_ref, atol=1e-10)
    np.testing.assert_allclose(s.normal(u, v), graph_normal(fx, fz), atol=1e-12)
    I, II = s.fundamental_forms(u, v)
    np.testing.assert_allclose(I[:, 0, 1], np.sum(expected[(1, 0)] * expected[(0, 1)], -1), atol=1e-12)
    np.testing.assert_allclose(II[:, 0, 0], np.sum(expected[(2, 0)] * graph_normal(fx, fz), -1), atol=1e-10)


def test_numpy_grid_derivatives_and_curvature_match_the_exact_polynomial(cubic_surface):
    """The NumPy path (scipy's basis, NumPy curvature) on a grid gives the analytic surface too."""
    s = cubic_surface
    u, v = np.linspace(0.0, 1.0, 7), np.linspace(0.1, 0.9, 5)
    U, V = np.meshgrid(u, v, indexing="ij")
    Lx, Lz = XR[1] - XR[0], ZR[1] - ZR[0]
    f, fx, fz, fxx, fxz, fzz = cubic(XR[0] + U * Lx, ZR[1] - V * Lz)
    d = s.grid_derivatives(u, v, 2)
    assert all(type(a) is np.ndarray and a.shape == (7, 5, 3) for a in d.values())
    np.testing.assert_allclose(d[(0, 0)][..., 1], f, atol=1e-12)
    np.testing.assert_allclose(d[(1, 1)][..., 1], -Lx * Lz * fxz, atol=1e-10)
    H, K = curvature.mean_gaussian(d)
    assert type(H) is np.ndarray  # no JAX dispatch on NumPy input
    H_ref, K_ref = graph_curvature(fx, fz, fxx, fxz, fzz)
    np.testing.assert_allclose(H, H_ref, atol=1e-10)
    np.testing.assert_allclose(K, K_ref, atol=1e-10)
    np.testing.assert_allclose(curvature.normal(d), graph_normal(fx, fz), atol=1e-12)


def test_principal_curvatures_and_directions_rodrigues(cubic_surface):
    """dn(e_i) = -k_i e_i, checked with finite differences of the closed-form normal."""
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0.05, 0.95, (2, 20))
    k1, k2, e1, e2 = (np.asarray(a) for a in cubic_surface.principal(u, v))
    x, z = XR[0] + u * (XR[1] - XR[0]), ZR[1] - v * (ZR[1] - ZR[0])
    H, K = graph_curvature(*cubic(x, z)[1:])
    disc = np.sqrt(H**2 - K)
    np.testing.assert_allclose(k1, H + disc, atol=1e-9)
    np.testing.assert_allclose(k2, H - disc, atol=1e-9)
    n = graph_normal(*cubic(x, z)[1:3])
    for k, e in ((k1, e1), (k2, e2)):
        h = 1e-6
        dn = (graph_normal(*cubic(x + h * e[:, 0], z + h * e[:, 2])[1:3]) - graph_normal(*cubic(x - h * e[:, 0], z - h * e[:, 2])[1:3])) / (2 * h)
        np.testing.assert_allclose(dn, -k[:, None] * e, atol=1e-6)
    np.testing.assert_allclose(np.cross(e1, e2), n, atol=1e-12)


def test_autodiff_jit_vmap(cubic_surface):
    s = cubic_surface
    u, v = 0.37, 0.61
    d = s.derivatives(u, v, 2)
    du = jax.jacfwd(lambda a: s(a, v))(u)
    dvv = jax.jacfwd(jax.jacfwd(lambda b: s(u, b)))(v)
    np.testing.assert_allclose(du, d[(1, 0)], atol=1e-12)
    np.testing.assert_allclose(dvv, d[(0, 2)], atol=1e-10)
    # S is linear in the control points: dS/dP_ij = N_i(u) N_j(v)
    grad = jax.grad(lambda cp: BSplineSurface(cp, s.degree, s.knots)(u, v)[1])(s.control_points)
    Nu = basis_matrices(s.knots[0], 3, [u], 0)[0][0]
    Nv = basis_matrices(s.knots[1], 3, [v], 0)[0][0]
    np.testing.assert_allclose(grad[..., 1], np.outer(Nu, Nv), atol=1e-14)
    batch = jnp.stack([s.control_points, 2 * s.control_points])
    out = jax.vmap(lambda cp: BSplineSurface(cp, s.degree, s.knots).curvature(u, v)[0])(batch)
    np.testing.assert_allclose(out, [s.curvature(u, v)[0], BSplineSurface(batch[1], s.degree, s.knots).curvature(u, v)[0]], atol=1e-12)
    np.testing.assert_allclose(jax.jit(lambda s: s.curvature(u, v)[1])(s), s.curvature(u, v)[1], atol=1e-12)


def test_curve_parabola_derivatives_and_arc_length():
    c = BSplineCurve(np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 1.0]]), degree=2)  # (u, u^2)
    u = np.linspace(0, 1, 7)
    d = c.derivatives(u, 2)
    np.testing.assert_allclose(d[0], np.stack([u, u**2], -1), atol=1e-14)
    np.testing.assert_allclose(d[1], np.stack([np.ones_like(u), 2 * u], -1), atol=1e-13)
    np.testing.assert_allclose(d[2], np.tile([0.0, 2.0], (7, 1)), atol=1e-12)

    def length(s):  # closed form of int_0^s sqrt(1 + 4u^2) du
        return s * np.sqrt(1 + 4 * s**2) / 2 + np.arcsinh(2 * s) / 4

    assert abs(float(c.arc_length()) - length(1.0)) < 1e-12
    assert abs(float(c.arc_length(0.2, 0.7)) - (length(0.7) - length(0.2))) < 1e-12
    assert abs(float(jax.grad(lambda s: c.arc_length(0.0, s))(0.5)) - np.sqrt(2.0)) < 1e-12


def test_invalid_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="expected 10 knots"):
        BSplineSurface(np.zeros((6, 5, 3)), (3, 3), ((0, 0, 0, 0, 1, 1, 1, 1), KNOTS[1]))
    with pytest.raises(ValueError, match=r"\(n_u, n_v, 3\)"):
        BSplineSurface(np.zeros((6, 5, 2)))
    with pytest.raises(ValueError, match="non-decreasing"):
        BSplineCurve(np.zeros((4, 3)), 1, (0, 0, 0.6, 0.4, 1, 1))
    with pytest.raises(ValueError, match=r"shape \(m, 3\)"):
        fit_surface(np.zeros((10, 2)))


# --- umbilics ------------------------------------------------------------------------


@pytest.mark.parametrize("a", [0.0, 1.7])  # plane (exact umbilic everywhere) and paraboloid apex
def test_umbilic_values_and_gradients_finite(a):
    pts, uv = graph_samples(lambda x, z: a * (x**2 + z**2), (-0.1, 0.1), (-0.1, 0.1), 9)
    s = lsq_surface(pts, uv, ((0,) * 3 + (1,) * 3,) * 2, (2, 2))
    k1, k2, e1, e2 = s.principal(0.5, 0.5)
    np.testing.assert_allclose([k1, k2], [2 * a, 2 * a], atol=1e-9)
    assert np.all(np.isfinite(np.r_[e1, e2]))

    def loss(cp, uv):
        k1, k2, e1, e2 = BSplineSurface(cp, s.degree, s.knots).principal(uv[0], uv[1])
        return k1 - 2 * k2 + jnp.sum(e1 * jnp.array([1.0, 2.0, 3.0]))

    g_cp, g_uv = jax.grad(loss, argnums=(0, 1))(s.control_points, jnp.array([0.5, 0.5]))
    assert np.all(np.isfinite(g_cp)) and np.all(np.isfinite(g_uv))
    assert np.all(np.isfinite(jax.grad(lambda cp: BSplineSurface(cp, s.degree, s.knots).curvature(0.5, 0.5)[0])(s.control_points)))


# --- analytic shapes fitted from samples -----------------------------------------------

R_SPHERE, R_CYL, R_T, R_TUBE, R_SADDLE = 0.4, 0.3, 0.35, 0.25, 0.25


def _torus_k(x, y, z):
    rho = np.hypot(x, z)
    k2 = (rho - R_T) / (R_TUBE * rho)
    return 0.5 * (1 / R_TUBE + k2), k2 / R_TUBE


def _saddle_k(x, y, z):
    sx, sz = np.sqrt(R_SADDLE**2 + x**2), np.sqrt(R_SADDLE**2 + z**2)
    return graph_curvature(x / sx, -z / sz, R_SADDLE**2 / sx**3, 0.0 * x, -(R_SADDLE**2) / sz**3)


SHAPES = {
    "sphere": (lambda x, z: R_SPHERE - np.sqrt(R_SPHERE**2 - x**2 - z**2), (0.0, 0.0),
               lambda x, y, z: (np.full_like(x, 1 / R_SPHERE), np.full_like(x, 1 / R_SPHERE**2))),
    "cylinder": (lambda x, z: R_CYL - np.sqrt(R_CYL**2 - x**2), (0.0, 0.0),
                 lambda x, y, z: (np.full_like(x, 0.5 / R_CYL), 0.0 * x)),
    "torus": (lambda x, z: -np.sqrt(R_TUBE**2 - (np.hypot(x, z) - R_T) ** 2), (R_T, 0.0), _torus_k),
    "saddle": (lambda x, z: np.sqrt(R_SADDLE**2 + x**2) - np.sqrt(R_SADDLE**2 + z**2), (0.0, 0.0), _saddle_k),
}
# documented fit tolerance (docs/geometry.md): default 8 x 8 degree-4 fit of a 200 mm patch with
# curvature radii >= 0.25 m from 31 x 31 samples: distance <= 1e-6 m, |dH| <= 1e-2 /m,
# |dK| <= 5e-2 /m^2 (< 1 % of max |K|), largest at the patch boundary
FIT_TOL = dict(dist=1e-6, H=1e-2, K=5e-2)


@pytest.mark.parametrize("name", list(SHAPES))
def test_fitted_analytic_shapes_curvature(name):
    f, (cx, cz), exact = SHAPES[name]
    pts, _ = graph_samples(f, (cx - 0.1, cx + 0.1), (cz - 0.1, cz + 0.1), 31)
    fit = fit_surface(pts)
    assert fit.max_error < FIT_TOL["dist"]
    U, V = fit.surface.grid(21)
    X = np.asarray(fit.surface(U, V))
    H_ref, K_ref = exact(X[..., 0], X[..., 1], X[..., 2])
    H, K = fit.surface.curvature(U, V)
    assert np.abs(H - H_ref).max() < FIT_TOL["H"]
    assert np.abs(K - K_ref).max() < FIT_TOL["K"]
    k1, k2, e1, e2 = (np.asarray(a) for a in fit.surface.principal(U, V))
    n = np.asarray(fit.surface.normal(U, V))
    for a, b in ((e1, e1), (e2, e2), (n, n)):
        np.testing.assert_allclose(np.sum(a * b, -1), 1.0, atol=1e-12)
    for a, b in ((e1, e2), (e1, n), (e2, n)):
        np.testing.assert_allclose(np.sum(a * b, -1), 0.0, atol=1e-12)
    if name == "cylinder":  # straight rulings along z
        assert np.abs(np.abs(e2[..., 2]) - 1).max() < 1e-4
    if name == "torus":  # the patch straddles the parabolic circle: mixed K
        assert K.min() < -0.3 and K.max() > 0.3


# --- fitting reproduces, moves rigidly ------------------------------------------------


@pytest.fixture(scope="module")
def wavy():
    """7 x 6 bicubic surface, x and z linear in u and v (Greville abscissae), random heights
    even in x and z: its best-fit plane is x-z, so footprint parameters are the true ones."""
    rng = np.random.default_rng(3)
    knots = [np.asarray(clamped_knots(n, 3)) for n in (7, 6)]
    greville = [np.array([k[i + 1 : i + 4].mean() for i in range(len(k) - 4)]) for k in knots]
    X, Z = np.meshgrid(-0.1 + 0.2 * greville[0], 0.1 - 0.2 * greville[1], indexing="ij")
    Y = 0.01 * rng.standard_normal(X.shape)
    Y = Y + Y[::-1] + Y[:, ::-1] + Y[::-1, ::-1]
    return BSplineSurface(np.stack([X, Y, Z], -1), (3, 3))


def test_fit_reproduces_own_samples(wavy):
    U, V = wavy.grid(30)
    pts = np.asarray(wavy(U, V)).reshape(-1, 3)
    uv = np.stack([U.ravel(), V.ravel()], 1)
    given = fit_surface(pts, uv, n_ctrl=(7, 6), degree=(3, 3), fairness=0.0)
    np.testing.assert_allclose(given.surface.control_points, wavy.control_points, atol=1e-12)
    auto = fit_surface(pts, n_ctrl=(7, 6), degree=(3, 3), fairness=0.0)
    np.testing.assert_allclose(auto.params, uv, atol=1e-12)
    np.testing.assert_allclose(auto.surface.control_points, wavy.control_points, atol=1e-12)
    assert auto.max_error < 1e-12


def test_fit_moves_rigidly(wavy):
    pts = np.asarray(wavy(*wavy.grid(25))).reshape(-1, 3)
    R = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    t = np.array([0.3, -0.2, 1.5])
    fit = fit_surface(pts)
    moved = fit_surface(pts @ R.T + t, normal_hint=R @ [0, 1, 0], axis_hint=R @ [1, 0, 0])
    np.testing.assert_allclose(moved.surface.control_points, np.asarray(fit.surface.control_points) @ R.T + t, atol=1e-9)
    assert abs(moved.rms - fit.rms) < 1e-12


def test_extension_continues_polynomial(cubic_surface):
    ext, (u0, u1, v0, v1) = extend_surface(cubic_surface, 0.02)
    u = np.linspace(0, 1, 9)
    np.testing.assert_allclose(ext(u0 + u * (u1 - u0), v0 + u * (v1 - v0)), cubic_surface(u, u), atol=1e-12)
    corner = np.asarray(ext(0.0, 0.0))  # beyond the original boundary
    assert corner[0] < XR[0] - 0.015 and corner[2] > ZR[1] + 0.015
    assert abs(corner[1] - cubic(corner[0], corner[2])[0]) < 1e-12


def test_fit_curve_to_circle_polyline():
    th = np.linspace(0, 2 * np.pi / 3, 100)
    poly = 0.3 * np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    fit = fit_curve(poly, n_ctrl=8, degree=3)
    dense = np.asarray(fit.curve(np.linspace(0, 1, 500)))
    assert np.abs(np.linalg.norm(dense, axis=1) - 0.3).max() < 2e-5  # cubic, 5 spans on 0.63 m
    np.testing.assert_allclose(dense[[0, -1]], poly[[0, -1]], atol=1e-15)
    assert abs(float(fit.curve.arc_length()) - 0.3 * 2 * np.pi / 3) < 2e-5


def test_triangulate_edge_length_and_orientation(cubic_surface):
    h = 0.01
    verts, faces, uv = triangulate(cubic_surface, h)
    tri = verts[faces]
    first = tri[: len(faces) // 2]  # triangles (i, j), (i+1, j), (i+1, j+1): two grid edges each
    lengths = np.linalg.norm(first[:, [1, 2]] - first[:, [0, 1]], axis=-1)
    assert lengths.max() < 1.1 * h and lengths.mean() > 0.8 * h
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(fn[:, 1] > 0)  # oriented with the surface normal (+y)
    np.testing.assert_allclose(verts, np.asarray(cubic_surface(uv[:, 0], uv[:, 1])), atol=1e-15)
