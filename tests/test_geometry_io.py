"""Mesh and control-point I/O round trips, load_panel, and clear errors for bad files."""
import json

import numpy as np
import pytest

from flexmold_jax import panels
from flexmold_jax.geometry import (
    BSplineCurve,
    fit_curve,
    read_curve,
    read_mesh,
    read_surface,
    triangulate,
    write_curve,
    write_mesh,
    write_surface,
)

MESH_SUFFIXES = [".obj", ".ply", ".stl", ".vtu", ".vtk"]


@pytest.fixture(scope="module")
def tp3():
    return panels.get("TP3")


@pytest.mark.parametrize("suffix", MESH_SUFFIXES)
def test_surface_mesh_round_trip(tmp_path, tp3, suffix):
    path = tmp_path / f"tp3{suffix}"
    write_surface(path, tp3.surface, edge_length=0.01)
    verts, faces, _ = triangulate(tp3.surface, 0.01)
    points, tri, data = read_mesh(path)
    assert len(tri) == len(faces)
    # STL keeps no vertex indices: compare triangle corner coordinates
    np.testing.assert_allclose(points[tri], verts[faces], atol=1e-7 if suffix == ".stl" else 1e-15)
    if suffix in (".vtu", ".vtk", ".ply"):
        np.testing.assert_allclose(np.stack([data["u"], data["v"]], 1), triangulate(tp3.surface, 0.01)[2], atol=1e-15)
        H, K = tp3.surface.curvature(data["u"], data["v"])
        np.testing.assert_allclose(data["K"], K, atol=1e-12)
        np.testing.assert_allclose(data["H"], H, atol=1e-12)


def test_load_panel_from_mesh_reports_fit_error(tmp_path, tp3):
    path = tmp_path / "target.ply"
    write_surface(path, tp3.surface, edge_length=0.005)
    loaded = panels.load_panel(path)
    assert loaded.name == "target" and loaded.fit_rms is not None
    assert loaded.fit_max < 2e-6 and loaded.fit_rms <= loaded.fit_max
    ref, got = panels.measure(tp3.surface), panels.measure(loaded.surface)
    assert got["K_min"] == pytest.approx(ref["K_min"], rel=0.02)
    assert got["K_max"] == pytest.approx(ref["K_max"], rel=0.05)
    assert float(loaded.surface.normal(0.5, 0.5)[1]) > 0.9  # oriented up


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_control_point_round_trip(tmp_path, tp3, suffix):
    write_surface(tmp_path / f"s{suffix}", tp3.surface)
    back = read_surface(tmp_path / f"s{suffix}")
    assert back.degree == tp3.surface.degree and back.knots == tp3.surface.knots
    np.testing.assert_array_equal(back.control_points, tp3.surface.control_points)
    panel = panels.load_panel(tmp_path / f"s{suffix}", name="TP3 copy")
    assert panel.name == "TP3 copy" and panel.fit_rms is None
    curve = BSplineCurve(np.random.default_rng(0).normal(size=(6, 3)), 3, (0, 0, 0, 0, 0.3, 0.6, 1, 1, 1, 1))
    write_curve(tmp_path / f"c{suffix}", curve)
    back = read_curve(tmp_path / f"c{suffix}")
    assert back.knots == curve.knots
    np.testing.assert_array_equal(back.control_points, curve.control_points)


def test_json_layout_is_documented_keys(tmp_path, tp3):
    write_surface(tmp_path / "s.json", tp3.surface)
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["type"] == "bspline_surface" and data["degree"] == [4, 4]
    assert np.shape(data["control_points"]) == (8, 8, 3) and len(data["knots_u"]) == 13


def test_rhino_3dm_round_trip(tmp_path, tp3):
    rhino3dm = pytest.importorskip("rhino3dm")
    write_surface(tmp_path / "s.3dm", tp3.surface)
    back = read_surface(tmp_path / "s.3dm")
    np.testing.assert_allclose(back.control_points, tp3.surface.control_points, atol=1e-15)
    np.testing.assert_allclose(np.r_[back.knots[0]], np.r_[tp3.surface.knots[0]], atol=1e-15)
    # Rhino usually stores a surface as a one-face Brep
    model = rhino3dm.File3dm()
    model.Objects.AddBrep(rhino3dm.Brep.CreateFromSurface(rhino3dm.File3dm.Read(str(tmp_path / "s.3dm")).Objects[0].Geometry))
    model.Write(str(tmp_path / "brep.3dm"), 7)
    np.testing.assert_allclose(read_surface(tmp_path / "brep.3dm").control_points, tp3.surface.control_points, atol=1e-15)
    curve = BSplineCurve(np.array([[0.0, 0, 0], [0.1, 0.02, 0], [0.2, 0, 0.05], [0.3, 0.01, 0.0]]), 2)
    write_curve(tmp_path / "c.3dm", curve)
    np.testing.assert_allclose(read_curve(tmp_path / "c.3dm")(np.linspace(0, 1, 5)), curve(np.linspace(0, 1, 5)), atol=1e-15)


def test_curve_polyline_round_trip(tmp_path):
    curve = BSplineCurve(np.array([[0.0, 0, 0], [0.1, 0.03, 0], [0.2, -0.01, 0.02], [0.3, 0.0, 0.0], [0.35, 0.02, 0.01]]), 3)
    write_curve(tmp_path / "c.vtu", curve, n_samples=300)
    back = read_curve(tmp_path / "c.vtu", n_ctrl=12)
    samples = np.asarray(curve(np.linspace(0, 1, 300)))
    ref = fit_curve(samples, n_ctrl=12)  # the polyline comes back exactly, then is fitted
    np.testing.assert_allclose(back.control_points, ref.curve.control_points, atol=1e-12)
    assert ref.max_error < 5e-5


def test_bad_files_give_clear_errors(tmp_path):
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(ValueError, match="empty mesh"):
        read_mesh(tmp_path / "empty.obj")
    (tmp_path / "broken.ply").write_text("this is not a ply file\n")
    with pytest.raises(ValueError, match="could not read as a ply mesh"):
        panels.load_panel(tmp_path / "broken.ply")
    (tmp_path / "broken.vtu").write_text("<VTKFile")
    with pytest.raises(ValueError, match="could not read as a vtu mesh"):
        read_mesh(tmp_path / "broken.vtu")
    (tmp_path / "bad_index.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 2 9\n")
    with pytest.raises(ValueError, match="face indices"):
        read_mesh(tmp_path / "bad_index.obj")
    with pytest.raises(FileNotFoundError):
        read_mesh(tmp_path / "missing.stl")
    with pytest.raises(ValueError, match="unsupported mesh format '.xyz'"):
        read_mesh(tmp_path / "points.xyz")
    (tmp_path / "wrong.json").write_text(json.dumps({"type": "nurbs"}))
    with pytest.raises(ValueError, match="expected type 'bspline_surface' or 'bspline_curve'"):
        read_surface(tmp_path / "wrong.json")
    (tmp_path / "short.json").write_text(json.dumps({"type": "bspline_surface", "degree": [3, 3]}))
    with pytest.raises(ValueError, match="missing key 'knots_u'"):
        read_surface(tmp_path / "short.json")
    write_mesh(tmp_path / "line.vtu", np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="polyline"):
        read_curve(tmp_path / "line.vtu")


@pytest.mark.parametrize("suffix", [".vtu", ".ply"])
def test_write_mesh_point_data_and_atomic_replace(tmp_path, suffix):
    """Bool point data is stored as uint8, other dtypes as given; an (n, k) array stays one array
    in VTU and becomes k columns name_0 ... in PLY. The file is written through a temporary file
    in the same folder, which is gone afterwards (also for the output.write_membrane wrapper)."""
    import meshio

    from flexmold_jax.output import write_membrane

    x = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    F = np.array([[0, 2, 1], [1, 2, 3]])
    data = {"pinned": np.array([True, False, False, True]), "curve": np.array([-1, 0, 1, 1], np.int32),
            "displacement": np.arange(12.0).reshape(4, 3)}
    for path in (write_mesh(tmp_path / f"a{suffix}", x, F, data), write_membrane(tmp_path / f"b{suffix}", x, F, data)):
        m = meshio.read(path)
        np.testing.assert_array_equal(m.points, x)
        np.testing.assert_array_equal(np.asarray(m.point_data["pinned"]).ravel(), data["pinned"].astype(np.uint8))
        np.testing.assert_array_equal(np.asarray(m.point_data["curve"]).ravel(), data["curve"])
        if suffix == ".vtu":
            np.testing.assert_array_equal(m.point_data["displacement"], data["displacement"])
        else:
            got = np.stack([np.asarray(m.point_data[f"displacement_{i}"]).ravel() for i in range(3)], 1)
            np.testing.assert_array_equal(got, data["displacement"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"a{suffix}", f"b{suffix}"]
