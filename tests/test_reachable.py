"""Targets the machine itself made (flexmold_jax.design.reachable), on a coarse mesh.

The family of ``benchmarks/reachable.py`` at the default resolution is a study; here its parts are
checked for what the study rests on: the crop lies where it was asked to, the pose maps the panel
back onto the machine's own membrane, a mesh file round trip and the loader's B-spline keep the
shape, and the design loop started at the true boards, pressure and pose keeps them (the truth is
a fixed point of the loop, so what a design from the Weingarten start leaves is the loop's).
"""
import numpy as np
import pytest
from scipy.spatial import Delaunay

import flexmold_jax as fm
from flexmold_jax.design import DesignOptions, Target, distances, optimize_supports
from flexmold_jax.design.reachable import made_target, quad_supports, write_target_mesh
from flexmold_jax.design.search import support_height
from flexmold_jax.geometry.polyline import closest_on_polyline
from flexmold_jax.machine import MembraneConfig, default_scene

COARSE = MembraneConfig(edge=0.02, coarse_edge=0.03, fine_half_size=0.16, band_edge=None)
ROTVEC, SHIFT = (0.012, 0.06, -0.009), (0.01, -0.035, 0.006)


@pytest.fixture(scope="module")
def made():
    """A skewed, twisted, sagging quadrilateral with 15 mm corner gaps, cropped 30 mm inside."""
    supports = quad_supports([(-0.125, -0.14), (0.145, -0.115), (0.125, 0.15), (-0.14, 0.12)],
                             [0.05, 0.058, 0.047, 0.055], sag=0.006, gap=0.015)
    scene = default_scene(membrane=COARSE, supports=supports, pressure=-800.0)
    return made_target(scene, margin=0.03, rotvec=ROTVEC, shift=SHIFT)


def test_quad_supports_follow_corners_heights_sag_and_gap():
    corners = [(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)]
    s = quad_supports(corners, [0.05, 0.06, 0.05, 0.06], sag=0.004, gap=0.02, samples=5)
    first = s[0].array
    np.testing.assert_allclose(first[[0, -1]][:, [0, 2]], [[-0.08, -0.1], [0.08, -0.1]], atol=1e-15)
    # tau = 0.5: halfway between the corner heights, 4 mm lower
    np.testing.assert_allclose(first[2, 1], 0.055 - 0.004, atol=1e-15)
    with pytest.raises(ValueError, match="leaves nothing"):
        quad_supports(corners, [0.05] * 4, gap=0.1)


def test_crop_lies_inside_the_boards_and_the_pose_maps_it_back_onto_the_membrane(made):
    machine = made.points @ made.R.T + made.t
    # the same points as the machine's own membrane vertices, to rounding
    x = np.asarray(made.deflation.x)
    nearest = np.min(np.linalg.norm(machine[:, None] - x[None], axis=2), axis=1)
    assert nearest.max() < 1e-12
    gap = np.min([closest_on_polyline(s.array[:, [0, 2]], machine[:, [0, 2]]).distance
                  for s in made.scene.supports], axis=0)
    assert gap.min() >= 0.03 and np.abs(machine[:, [0, 2]]).max() <= 0.1
    assert made.pressure == -800.0 and len(made.faces) > 50


def test_mesh_file_and_loader_keep_the_made_shape(made, tmp_path):
    path = tmp_path / "made.ply"
    write_target_mesh(made, path)
    panel = fm.load_panel(path)
    assert panel.fit_rms < 5e-5  # the 8 x 8 B-spline passes within 0.05 mm (rms) of the crop's vertices
    samples = Target.from_panel(panel, made.R, made.t, samples=21)
    # where the crop has data: the surface's samples over the crop's footprint (beyond it, at the
    # corners of the parameter square, the fit extrapolates)
    over = Delaunay(made.points[:, [0, 2]]).find_simplex(samples.points[:, [0, 2]]) >= 0
    d = distances(made.deflation.x, made.scene.mesh.F, samples.posed[over])
    assert over.sum() > 200 and d.max() < 1e-3  # 20 mm triangles: chord sag dominates


def test_the_truth_is_a_fixed_point_of_the_design_loop(made):
    """Started at the true boards, pressure and pose (the target given by the crop's own vertices),
    one round of the recommended loop, verified from scratch, stays on the made membrane."""
    target = Target(made.points, made.R, made.t)
    opts = DesignOptions(rounds=1, h0=support_height(made.scene))
    d = optimize_supports(made.scene, target, opts)
    assert abs(d.p_star - made.pressure) < 5.0
    assert d.metrics["verification"]["mae_mm"] < 0.01
    assert d.metrics["verification"]["max_mm"] < 0.05
    for c, s in zip(d.curves, made.scene.supports):
        assert closest_on_polyline(np.asarray(c), s.array).distance.max() < 1e-3  # within the trust radius
