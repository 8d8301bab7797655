"""Initial support curves (paper Sec. 4.2, Fig. 7, Eq. 7): fillet-pipe centerlines, h0, levelling, placement."""

import numpy as np
import pytest
from scipy.interpolate import NdBSpline
from scipy.optimize import least_squares

from flexmold_jax import panels
from flexmold_jax.design.supports import InitialSupports, initial_height, initial_supports
from flexmold_jax.design.weingarten import WeingartenOptions, weingarten_fit

R_CONTACT = 0.0065


@pytest.fixture(scope="module")
def tp3():
    panel = panels.get("TP3")  # saddle: the loop is far from planar
    fit = weingarten_fit(panel)
    return panel, fit, initial_supports(fit, panel)


def _scipy_surface(surface):
    """The B-spline evaluated by scipy (independent of the JAX evaluator): value and first derivatives."""
    spl = NdBSpline(surface.knots, np.asarray(surface.control_points), surface.degree)
    return lambda uv, nu=(0, 0): spl(np.atleast_2d(uv), nu=nu)


def _closest(S, p, uv0):
    """Closest point on S to p by least squares on (u, v) from uv0: (distance, foot uv)."""
    res = least_squares(lambda uv: S(uv)[0] - p, uv0, jac=lambda uv: np.stack([S(uv, (1, 0))[0], S(uv, (0, 1))[0]], 1),
                        bounds=([-0.1, -0.1], [1.1, 1.1]), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return np.linalg.norm(res.fun), res.x


def _to_panel(sup, X):
    return (X - sup.t) @ sup.R  # inverse of x -> R x + t


def _centroid(curves):
    mids = np.concatenate([0.5 * (c[1:] + c[:-1]) for c in curves])
    w = np.concatenate([np.linalg.norm(np.diff(c, axis=0), axis=1) for c in curves])
    return (w[:, None] * mids).sum(0) / w.sum()


def test_centerlines_touch_surface_and_plane_at_contact_radius(tp3):
    panel, fit, sup = tp3
    assert isinstance(sup, InitialSupports) and len(sup.curves) == 4
    assert all(c.shape == (64, 3) for c in sup.curves)
    S = _scipy_surface(fit.surface)
    g = np.linspace(0, 1, 201)
    U, V = np.meshgrid(g, g, indexing="ij")
    dense = S(np.stack([U.ravel(), V.ravel()], 1))
    for curve, (axis, value, sign) in zip(sup.curves, sup.planes):
        local = _to_panel(sup, curve)
        # distance to the section plane, on the side away from the panel
        np.testing.assert_allclose(sign * (local[:, axis] - value), R_CONTACT, atol=1e-9)
        for p in local[::3]:
            k = np.argmin(np.sum((dense - p) ** 2, axis=1))
            dist, uv = _closest(S, p, np.array([U.ravel()[k], V.ravel()[k]]))
            assert abs(dist - R_CONTACT) < 1e-6
            n = np.cross(S(uv, (1, 0))[0], S(uv, (0, 1))[0])
            assert np.dot(p - S(uv)[0], n) < 0  # below the membrane (its -normal side)
    # section planes at plane_offset outside the panel's bounding box
    U, V = panels.get("TP3").surface.grid(101)
    P = np.asarray(panel.surface(U, V)).reshape(-1, 3)
    box = {(0, 1.0): P[:, 0].max(), (2, 1.0): P[:, 2].max(), (0, -1.0): P[:, 0].min(), (2, -1.0): P[:, 2].min()}
    for axis, value, sign in sup.planes:
        assert value == pytest.approx(box[(axis, sign)] + sign * 0.02, abs=1e-6)


def test_curves_form_a_closed_loop(tp3):
    _, _, sup = tp3
    for a, b in zip(sup.curves, sup.curves[1:] + sup.curves[:1]):
        np.testing.assert_allclose(a[-1], b[0], atol=1e-9)


def test_levelling_and_placement(tp3):
    _, _, sup = tp3
    assert sup.bbox_height_after <= sup.bbox_height_before + 1e-12
    X = np.concatenate(sup.curves)
    assert np.ptp(X[:, 1]) == pytest.approx(sup.bbox_height_after, abs=1e-12)
    np.testing.assert_allclose(_centroid(sup.curves), [0.0, sup.h0, 0.0], atol=1e-9)
    R = sup.R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    tx, tz = sup.rotation_angles
    Rx = np.array([[1, 0, 0], [0, np.cos(tx), -np.sin(tx)], [0, np.sin(tx), np.cos(tx)]])
    Rz = np.array([[np.cos(tz), -np.sin(tz), 0], [np.sin(tz), np.cos(tz), 0], [0, 0, 1]])
    np.testing.assert_allclose(R, Rz @ Rx, atol=1e-12)
    # no rotation does better than the chosen one on a small grid around it
    local = _to_panel(sup, X)
    c = _to_panel(sup, np.array([0.0, sup.h0, 0.0]))
    for dx in (-1e-3, 0, 1e-3):
        for dz in (-1e-3, 0, 1e-3):
            a, b = tx + dx, tz + dz
            Ra = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]]) @ np.array(
                [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
            assert np.ptp(((local - c) @ Ra.T)[:, 1]) >= sup.bbox_height_after - 1e-9


def test_initial_height_eq7():
    d = 0.66
    h0, rho = initial_height(1.0, 1.0, d)  # rho = 1 m
    assert rho == 1.0 and h0 == pytest.approx(1.0 - np.sqrt(1.0 - 0.33**2), rel=1e-12)
    assert initial_height(1.0, 0.0, d) == (0.0, np.inf)  # mu -> 0: flat membrane
    assert initial_height(1.0, 1e-12, d)[0] == pytest.approx(0.33**2 / 2e12, rel=1e-6)  # no cancellation
    assert initial_height(0.1, 1.0, d)[0] == 0.33  # rho < d/2: hemisphere
    assert initial_height(0.33 * (1 + 1e-9), 1.0, d)[0] == pytest.approx(0.33, rel=1e-3)  # continuous at d/2
    assert initial_height(0.0, 1.0, d)[0] == 0.33  # lam = 0 (constant mean curvature): rho = 0
    with pytest.raises(ValueError):
        initial_height(-1.0, 1.0, d)
    with pytest.raises(ValueError):
        initial_height(0.0, 0.0, d)


def test_keywords_set_the_radius_and_samples_and_bad_input_is_rejected(tp3):
    panel, fit, _ = tp3
    sup = initial_supports(fit, panel, contact_radius=0.004, plane_offset=0.01, samples=8)
    assert sup.contact_radius == 0.004 and all(c.shape == (8, 3) for c in sup.curves)
    axis, value, sign = sup.planes[0]
    np.testing.assert_allclose(sign * (_to_panel(sup, sup.curves[0])[:, axis] - value), 0.004, atol=1e-9)
    with pytest.raises(ValueError, match="footprint"):
        initial_supports(fit, panel, membrane_size=(0.2, 0.88))
    with pytest.raises(ValueError, match="membrane_size"):
        initial_supports(fit, panel, membrane_size=(0.66,))
    with pytest.raises(ValueError, match="WeingartenFit"):
        initial_supports(panel, panel)
    short = weingarten_fit(panel, WeingartenOptions(extension=0.005))
    with pytest.raises(ValueError, match="extension"):
        initial_supports(short, panel)
