"""COMPAS data in and out, and the design as one Rhino file: a panel given as a COMPAS Mesh designs
as the same mesh given as PLY; the results read back with compas.json_load and rhino3dm.

Both designs run on the coarse demo mesh (one round of four steps).
"""
import compas
import meshio
import numpy as np
import pytest
import rhino3dm
from compas.datastructures import Mesh
from compas.geometry import Frame, Polyline, Transformation

import flexmold_jax as fm
from flexmold_jax.geometry.fitting import triangulate
from flexmold_jax.geometry.io import compas_panel, load_panel
from flexmold_jax.output import write_compas, write_design

COARSE = fm.MembraneConfig(edge=0.02, coarse_edge=0.04, band_edge=0.004)
OPTIONS = fm.DesignOptions(rounds=1, max_steps=4)


@pytest.fixture(scope="module")
def panel_files(tmp_path_factory):
    """TP1 sampled into a mesh, as a PLY file (float64 vertices), a COMPAS Mesh and a COMPAS JSON file."""
    folder = tmp_path_factory.mktemp("interop")
    V, F, _ = triangulate(fm.panels.get("TP1").surface, 0.02)
    meshio.write(folder / "tp1.ply", meshio.Mesh(V, [("triangle", F)]))
    mesh = Mesh.from_vertices_and_faces(np.asarray(V).tolist(), np.asarray(F).tolist())
    compas.json_dump(mesh, str(folder / "tp1.json"))
    return folder, mesh


@pytest.fixture(scope="module")
def designs(panel_files):
    folder, mesh = panel_files
    scene = fm.MachineScene(membrane=COARSE)
    from_ply = fm.design_mold(load_panel(folder / "tp1.ply"), scene, OPTIONS)
    from_compas = fm.design_mold(compas_panel(mesh, "tp1"), scene, OPTIONS)
    return from_ply, from_compas


def test_a_compas_mesh_designs_as_the_same_mesh_in_a_ply(designs):
    from_ply, from_compas = designs
    gap = max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in zip(from_ply.curves, from_compas.curves))
    print(f"COMPAS Mesh vs PLY: boards differ by {gap:.3g} m, p* {from_compas.p_star!r} vs {from_ply.p_star!r} Pa")
    assert len(from_compas.curves) == 4 and gap <= 1e-9
    assert from_compas.p_star == pytest.approx(from_ply.p_star, rel=1e-12)


def test_compas_json_and_mesh_give_the_ply_panel(panel_files):
    folder, mesh = panel_files
    ply = load_panel(folder / "tp1.ply").surface.control_points
    np.testing.assert_array_equal(compas_panel(mesh).surface.control_points, ply)
    np.testing.assert_array_equal(load_panel(folder / "tp1.json").surface.control_points, ply)  # as a config's panel.file


def test_not_a_mesh_is_refused(tmp_path):
    with pytest.raises(ValueError, match="expected a COMPAS Mesh, found Polyline"):
        compas_panel(Polyline([[0, 0, 0], [1, 0, 0]]))
    compas.json_dump(Polyline([[0, 0, 0], [1, 0, 0]]), str(tmp_path / "line.json"))
    with pytest.raises(ValueError, match="line.json: expected a COMPAS Mesh"):
        load_panel(tmp_path / "line.json")
    (tmp_path / "odd.json").write_text('{"dtype": "compas.geometry/NoSuchThing", "data": {}}')
    with pytest.raises(ValueError, match="odd.json: could not read as COMPAS JSON"):
        load_panel(tmp_path / "odd.json")


def test_results_read_back_with_compas_json_load(designs, tmp_path):
    design = designs[1]
    path = write_compas(design, tmp_path / "design.json")
    doc = compas.json_load(str(path))
    assert doc["schema"] == "flexmold_jax.compas/1"
    assert isinstance(doc["membrane"], Mesh) and isinstance(doc["target"], Mesh)
    assert isinstance(doc["frame"], Frame) and isinstance(doc["transformation"], Transformation)
    assert len(doc["boards"]) == 4 and all(isinstance(b, Polyline) for b in doc["boards"])
    for board, curve in zip(doc["boards"], design.curves):
        np.testing.assert_array_equal(np.asarray(board.points), np.asarray(curve))

    membrane = doc["membrane"]
    assert membrane.attributes["state"] == "verified"
    x = np.asarray(membrane.vertices_attributes("xyz"))
    np.testing.assert_array_equal(x, np.asarray(design.verification.x))
    d = np.asarray(membrane.vertices_attribute("distance_to_target"))
    contact = np.asarray(membrane.vertices_attribute("contact_curve"))
    np.testing.assert_array_equal(contact, np.asarray(design.verification.contact_curve))
    # a distance to the triangulated target is at most the distance to its nearest vertex
    target = np.asarray(doc["target"].vertices_attributes("xyz"))
    nearest = np.min(np.linalg.norm(x[:, None] - target[None], axis=2), axis=1)
    assert np.all(d >= 0) and np.all(d <= nearest + 1e-12) and d.min() < 1e-3

    # the pose: compas's own transformation takes the panel-frame points to the posed target
    panel_xyz = np.asarray(design.target.points)
    assert panel_xyz.shape == target.shape
    moved = np.asarray(compas.geometry.transform_points(panel_xyz.tolist(), doc["transformation"]))
    np.testing.assert_allclose(moved, target, rtol=0, atol=1e-12)
    from_frame = Transformation.from_frame(doc["frame"])
    np.testing.assert_allclose(np.asarray(from_frame.matrix), np.asarray(doc["transformation"].matrix), atol=1e-12)
    designed = np.asarray(compas.geometry.transform_points(panel_xyz.tolist(), doc["design_transformation"]))
    np.testing.assert_allclose(designed, np.asarray(design.target.posed), rtol=0, atol=1e-12)

    assert doc["p_star_pa"] == design.p_star
    assert doc["metrics"]["verification"]["mae_mm"] == design.metrics["verification"]["mae_mm"]
    assert set(doc["metrics"]) == {"optimized", "verification", "verification_fixed_pose", "initial"}


def test_design_3dm_holds_the_layers_and_objects(designs, tmp_path):
    design = designs[1]
    files = write_design(design, tmp_path, figures=False)
    model = rhino3dm.File3dm.Read(str(files["design.3dm"]))
    assert model.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Meters
    names = [layer.Name for layer in model.Layers]
    assert names == ["BOARD_0", "BOARD_1", "BOARD_2", "BOARD_3", "membrane", "target", "clamp_frame"]
    objects = {}
    for obj in model.Objects:
        objects.setdefault(names[obj.Attributes.LayerIndex], []).append(obj)
    assert sorted(objects) == sorted(names) and all(len(v) == 1 for v in objects.values())

    for i, curve in enumerate(design.curves):
        line = objects[f"BOARD_{i}"][0].Geometry.TryGetPolyline()
        got = np.array([[line[k].X, line[k].Y, line[k].Z] for k in range(line.Count)])
        np.testing.assert_array_equal(got, np.asarray(curve))
    mem = objects["membrane"][0]
    mesh = mem.Geometry
    vtu = meshio.read(tmp_path / "verification.vtu")  # the same membrane, written by meshio
    V = np.array([[q.X, q.Y, q.Z] for q in (mesh.Vertices.Point3dAt(k) for k in range(len(mesh.Vertices)))])
    np.testing.assert_array_equal(V, vtu.points)
    assert len(mesh.Faces) == len(vtu.cells_dict["triangle"]) and mesh.VertexColors.Count == len(V)
    d = vtu.point_data["distance_to_target"]
    colours = np.array([mesh.VertexColors[k][:3] for k in (int(np.argmin(d)), int(np.argmax(d)))])
    assert not np.array_equal(colours[0], colours[1])  # coloured by the distance
    text = dict(mem.Attributes.GetUserStrings())
    assert text["state"] == "verified" and float(text["mae_mm"]) == design.metrics["verification"]["mae_mm"]
    target = objects["target"][0].Geometry
    assert len(target.Vertices) == len(meshio.read(tmp_path / "target.vtu").points)
    frame = objects["clamp_frame"][0].Geometry.TryGetPolyline()
    corners = np.array([[frame[k].X, frame[k].Y, frame[k].Z] for k in range(frame.Count)])
    assert np.allclose(np.ptp(corners, axis=0), [COARSE.width, 0.0, COARSE.depth]) and frame.IsClosed
