"""Point-to-plane ICP of the panel pose (paper Sec. 5.4.1)."""
import numpy as np
import pytest

import flexmold_jax as fm
from flexmold_jax.design import closest_points, point_to_plane
from flexmold_jax.design.icp import icp_pose, project_to_rotation, rotation_exp


def _surface():
    """Smooth non-symmetric patch y = 0.3 x^2 + 0.2 x z - 0.5 z^2 + 0.4 x^3 on [-0.1, 0.1]^2, 40 x 40 cells."""
    mesh = fm.rectangle(0.2, 0.2, 41, 41)
    x = mesh.V_rest.copy()
    X, Z = x[:, 0], x[:, 2]
    x[:, 1] = 0.3 * X**2 + 0.2 * X * Z - 0.5 * Z**2 + 0.4 * X**3
    return x, mesh.F


def _samples_on_mesh(x, F, k, rng, margin=0.08):
    """k points exactly on the triangulated surface (random faces inside |x|, |z| < margin)."""
    c = x[F].mean(axis=1)
    inner = np.flatnonzero((np.abs(c[:, 0]) < margin) & (np.abs(c[:, 2]) < margin))
    f = rng.choice(inner, k)
    b = rng.dirichlet(np.ones(3), k)
    return np.einsum("ij,ijk->ik", b, x[F[f]])


def _to_panel_frame(s, R, t):
    """Machine-frame points s (k, 3) expressed in the panel frame of the pose (R, t): R^T (s - t)."""
    return (s - t) @ R


def test_paper_dofs_recover_a_tilt_and_lift(rng):
    x, F = _surface()
    s = _samples_on_mesh(x, F, 300, rng)
    deg = np.pi / 180
    w_true = np.array([2.0 * deg, 0.0, -1.5 * deg])  # tilts about x and z, no turn about y
    R_true, t_true = rotation_exp(w_true), np.array([0.0, 3e-3, 0.0])
    y = _to_panel_frame(s, R_true, t_true)
    res = icp_pose(x, F, y, np.eye(3), np.zeros(3))
    dw = np.array([res.R[2, 1] - res.R[1, 2], res.R[0, 2] - res.R[2, 0], res.R[1, 0] - res.R[0, 1]])
    R_err = res.R @ R_true.T
    angle = np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))
    assert angle < 1e-8, (angle, dw)
    assert np.abs(res.t - t_true).max() < 1e-9
    assert res.t[0] == 0.0 and res.t[2] == 0.0  # held at t0
    assert res.D < 1e-20 and res.iterations < 50
    h = np.array(res.history)
    assert np.all(np.diff(h) <= 0) and h[0] > 1e-8
    # D matches the JAX objective (with equal weights 1/k) at the final pose
    corr = closest_points(x, F, y @ res.R.T + res.t)
    D_jax = float(point_to_plane(x, F, corr, y, res.R, res.t, np.full(len(y), 1 / len(y))))
    assert abs(D_jax - res.D) <= 1e-12 * h[0]


def test_full_dofs_recover_a_general_pose(rng):
    x, F = _surface()
    s = _samples_on_mesh(x, F, 300, rng)
    deg = np.pi / 180
    R_true = rotation_exp(np.array([1.5, -2.0, 1.0]) * deg)
    t_true = np.array([2e-3, 3e-3, -1.5e-3])
    y = _to_panel_frame(s, R_true, t_true)
    res = icp_pose(x, F, y, np.eye(3), np.zeros(3), dofs="full", iterations=100)
    angle = np.arccos(np.clip((np.trace(res.R @ R_true.T) - 1) / 2, -1, 1))
    assert angle < 1e-8
    assert np.abs(res.t - t_true).max() < 1e-9
    assert np.all(np.diff(res.history) <= 0)


def test_paper_dofs_keep_the_in_plane_pose_of_t0(rng):
    """With a misplaced t0 in x/z the paper mode still only moves t along y, and D never increases."""
    x, F = _surface()
    y = _samples_on_mesh(x, F, 200, rng, margin=0.06)
    t0 = np.array([1e-3, 2e-3, -1e-3])
    w = rng.uniform(0.5, 1.5, len(y))
    res = icp_pose(x, F, y, np.eye(3), t0, w)
    assert res.t[0] == t0[0] and res.t[2] == t0[2]
    assert np.all(np.diff(res.history) <= 0) and res.history[-1] < res.history[0]
    assert np.allclose(res.R.T @ res.R, np.eye(3), atol=1e-14) and np.linalg.det(res.R) > 0


def test_projection_to_rotation():
    rng = np.random.default_rng(0)
    M = rotation_exp([0.3, -0.2, 0.1]) + 1e-3 * rng.standard_normal((3, 3))
    R = project_to_rotation(M)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-14) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(project_to_rotation(-np.eye(3)) @ project_to_rotation(-np.eye(3)).T, np.eye(3))
    assert np.linalg.det(project_to_rotation(np.diag([1.0, 1.0, -1.0]))) > 0


def test_bad_input_raises():
    x, F = _surface()
    y = x[:10] + 0.0
    bad = y.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError):
        icp_pose(x, F, bad, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError):
        icp_pose(x, F, y[:, :2], np.eye(3), np.zeros(3))
    with pytest.raises(ValueError):
        icp_pose(x, F, y, np.eye(2), np.zeros(3))
    with pytest.raises(ValueError):
        icp_pose(x, F, y, 2 * np.eye(3), np.zeros(3))
    with pytest.raises(ValueError):
        icp_pose(x, F, y, np.eye(3), np.zeros(3), np.ones(9))
    with pytest.raises(ValueError):
        icp_pose(x, F, y, np.eye(3), np.zeros(3), dofs="4")
