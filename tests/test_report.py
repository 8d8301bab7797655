"""Machine outputs and figures of a mold design (flexmold_jax.output.design), on a synthetic design."""
import csv
import json
import types

import numpy as np
import pytest

from flexmold_jax import panels
from flexmold_jax.output import design as report
from flexmold_jax.design.metrics import table1_metrics
from flexmold_jax.machine.deflate import height_at
from flexmold_jax.design import Target
from flexmold_jax.machine.scene import MembraneConfig, default_scene


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def synthetic_design():
    """A DesignResult-like namespace: a smooth bowl-shaped membrane under a posed TP1, no design loop."""
    scene = default_scene(membrane=MembraneConfig(edge=0.04, coarse_edge=None, band_edge=None))
    mesh = scene.mesh
    V = np.asarray(mesh.V_rest, dtype=float)
    F = np.asarray(mesh.F)
    bowl = 0.02 * np.cos(np.pi * V[:, 0] / 0.66) * np.cos(np.pi * V[:, 2] / 0.88)
    membrane = V + np.stack([np.zeros(len(V)), bowl, np.zeros(len(V))], 1)
    start = V + 0.5 * (membrane - V)
    snapshots = tuple(start + s * (membrane - start) for s in np.linspace(0, 1, 11))  # N = 10 steps
    R, t = _rot_x(0.02), np.array([0.0, 0.012, 0.0])
    target = Target.from_panel(panels.get("TP1"), R, t, samples=9)
    posed = target.posed
    history = []
    for k, x in enumerate(snapshots):
        m = table1_metrics(x, F, posed)
        h = dict(step=k, D=(m["rms_mm"] * 1e-3) ** 2 + 1e-9, eta=1e-3 * (k > 0), halvings=k % 2,
                 pose=dict(R=R.tolist(), t=t.tolist()), boundary_mae_mm=m["boundary_mae_mm"], seconds=0.1 * k)
        if k:
            h["mae_mm"] = m["mae_mm"]
        history.append(h)
    xv = membrane + np.array([0.0, 2e-4, 0.0])
    contact = np.full(len(V), -1)
    contact[:5] = [0, 1, 2, 3, 0]
    verification = types.SimpleNamespace(x=xv, pinned=np.asarray(mesh.boundary_vertex, bool) | (contact >= 0),
                                         contact_curve=contact, pressure=-900.0)
    metrics = {"initial": table1_metrics(snapshots[0], F, posed), "optimized": table1_metrics(membrane, F, posed),
               "verification": table1_metrics(xv, F, posed), "verification_fixed_pose": table1_metrics(xv, F, posed)}
    return types.SimpleNamespace(
        curves=[s.array for s in scene.supports], p_star=-900.0, R=R, t=t, scene=scene, membrane=membrane,
        metrics=metrics, history=tuple(history), snapshots=snapshots,
        timings=dict(weingarten=1.0, forward=2.0, optimize=3.0, extract=0.5, verify=1.5, total=8.0),
        init=types.SimpleNamespace(h0=0.05, R=np.eye(3), t=np.zeros(3)),
        fit=types.SimpleNamespace(lam=0.1, mu=0.2, p=-1.0, rms_distance=1e-4),
        verification=verification, target=target, h0=0.05, h0_eq7=0.33)


@pytest.fixture(scope="module")
def design():
    return synthetic_design()


@pytest.fixture(scope="module")
def written(design, tmp_path_factory):
    out = tmp_path_factory.mktemp("design")
    return out, report.write_design(design, out)


def test_every_file_written(written):
    out, files = written
    expected = {"metrics.json", "membrane.vtu", "membrane.ply", "verification.vtu", "target.vtu", "target.ply",
                "curves.csv", "curves.dxf", "machine.json", "fig11_row.png", "objective.png",
                "distances_kde.png", "curves.png"}
    assert expected <= set(files)
    for name, path in files.items():
        assert path.parent == out and path.is_file() and path.stat().st_size > 0, name
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_metrics_json_schema(written, design):
    data = json.loads((written[0] / "metrics.json").read_text())
    for key in ("schema", "optimized", "verification", "verification_fixed_pose", "initial", "p_star_pa", "steps",
                "h0_m", "h0_eq7_m", "timings_s", "history", "weingarten"):
        assert key in data, key
    assert data["schema"] == report.SCHEMA
    for block in ("optimized", "verification"):
        assert {"mae_mm", "max_mm", "x", "y", "z"} <= set(data[block])
        for a in "xyz":
            assert {"mae_mm", "max_mm"} <= set(data[block][a])
    assert data["optimized"]["mae_mm"] == pytest.approx(design.metrics["optimized"]["mae_mm"])
    assert data["steps"] == len(design.snapshots) - 1
    assert data["p_star_pa"] == -900.0
    assert [h["step"] for h in data["history"]] == list(range(len(design.history)))
    assert data["history"][0]["mae_mm"] == pytest.approx(design.metrics["initial"]["mae_mm"])
    assert {"step", "D_m2", "mae_mm", "boundary_mae_mm", "eta", "halvings", "seconds"} <= set(data["history"][1])
    assert set(data["weingarten"]) == {"lam", "mu", "p", "rms_distance_m"}


def test_meshes_read_back(written, design):
    import meshio

    m = meshio.read(written[0] / "membrane.vtu")
    np.testing.assert_allclose(m.points, design.membrane, atol=1e-12)
    assert {"distance_to_target", "pinned", "contact_curve"} <= set(m.point_data)
    t = meshio.read(written[0] / "target.vtu")
    k = design.target.points.shape[0]
    assert t.points.shape == (k, 3) and t.cells_dict["triangle"].shape == (2 * (int(np.sqrt(k)) - 1) ** 2, 3)
    np.testing.assert_allclose(t.points, design.target.posed, atol=1e-12)


def test_csv_round_trips_curves(written, design):
    with open(written[0] / "curves.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["curve", "index", "x_m", "y_m", "z_m"]
    for i, c in enumerate(design.curves):
        got = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows if int(r["curve"]) == i])
        assert [int(r["index"]) for r in rows if int(r["curve"]) == i] == list(range(len(c)))
        np.testing.assert_allclose(got, c, rtol=0, atol=1e-9)


def test_dxf_boards(written, design):
    import ezdxf

    doc = ezdxf.readfile(written[0] / "curves.dxf")
    assert doc.header["$INSUNITS"] == 4
    msp = doc.modelspace()
    for i, c in enumerate(design.curves):
        lines = msp.query(f'LWPOLYLINE[layer=="BOARD_{i}"]')
        assert len(lines) == 1
        uv = np.array([p[:2] for p in lines[0].get_points("xy")])
        assert uv.shape == (len(c), 2)
        d = np.array([c[-1, 0] - c[0, 0], c[-1, 2] - c[0, 2]])
        extent = np.ptp(c[:, [0, 2]] @ (d / np.linalg.norm(d))) * 1e3
        assert np.ptp(uv[:, 0]) == pytest.approx(extent, abs=1e-6)
        np.testing.assert_allclose(uv[:, 1], c[:, 1] * 1e3, atol=1e-6)  # v = machine height y, mm
        prof = msp.query(f'LWPOLYLINE[layer=="BOARD_{i}_PROFILE"]')
        assert len(prof) == 1 and prof[0].closed
        pv = np.array([p[:2] for p in prof[0].get_points("xy")])
        r = design.scene.supports[i].radius * 1e3
        assert pv[:, 1].max() == pytest.approx(uv[:, 1].max() + r, abs=0.05 * r)  # top edge: bullnose apex
        assert pv[:, 1].min() == pytest.approx(uv[:, 1].min() - report.BASE_DEPTH_MM)


def test_machine_json(written, design):
    data = json.loads((written[0] / "machine.json").read_text())
    s = data["sensor"]
    posed = design.target.posed
    assert s["x_m"] == pytest.approx(posed[:, 0].mean()) and s["z_m"] == pytest.approx(posed[:, 2].mean())
    h = height_at(design.membrane, design.scene.mesh.F, [[s["x_m"], s["z_m"]]])[0]
    assert np.isfinite(h) and s["target_height_m"] == pytest.approx(h, abs=1e-12)
    assert data["p_star_pa"] == -900.0 and data["h0_m"] == 0.05
    assert len(data["boards"]) == 4
    for b, c in zip(data["boards"], design.curves):
        o, d = np.array(b["origin_m"]), np.array(b["direction"])
        assert np.linalg.norm(d) == pytest.approx(1.0) and d[1] == 0.0
        u = (c - o) @ d
        assert b["length_m"] == pytest.approx(np.ptp(u))
        assert b["min_height_m"] == pytest.approx(c[:, 1].min()) and b["max_height_m"] == pytest.approx(c[:, 1].max())
        assert b["max_off_plane_m"] < 1e-9  # square_supports lie in vertical planes
        assert b["bullnose_radius_m"] == design.scene.supports[0].radius


def test_failure_leaves_no_partial_file(design, tmp_path, monkeypatch):
    import ezdxf.document

    def broken_saveas(self, filename, *a, **k):
        with open(filename, "w") as fh:
            fh.write("0\nSECTION\n")  # half a DXF
        raise OSError("disk full")

    monkeypatch.setattr(ezdxf.document.Drawing, "saveas", broken_saveas)
    with pytest.raises(OSError, match="disk full"):
        report.write_design(design, tmp_path, figures=False)
    names = {p.name for p in tmp_path.iterdir()}
    assert "curves.dxf" not in names and not [n for n in names if n.startswith(".")]
    assert "curves.csv" in names  # written before the failure, complete
    assert "machine.json" not in names


def test_figure_failure_is_atomic(design, tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    def broken_savefig(self, fname, *a, **k):
        open(fname, "wb").write(b"\x89PNG")
        raise RuntimeError("render crashed")

    monkeypatch.setattr(Figure, "savefig", broken_savefig)
    monkeypatch.setattr(report, "_fig11_pyvista", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("no GL")))
    with pytest.warns(RuntimeWarning, match="pyvista failed"), pytest.raises(RuntimeError, match="render crashed"):
        report.write_design(design, tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert "fig11_row.png" not in names and not [n for n in names if n.startswith(".")]


def test_matplotlib_fallback(design, tmp_path, monkeypatch):
    monkeypatch.setattr(report, "_fig11_pyvista", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("no GL")))
    with pytest.warns(RuntimeWarning, match="matplotlib"):
        files = report.write_design(design, tmp_path)
    assert files["fig11_row.png"].stat().st_size > 0


def test_fig11_steps():
    assert report.fig11_steps(0) == [0]
    assert report.fig11_steps(10) == [0, 1, 2, 5, 10]
    assert report.fig11_steps(40) == [0, 4, 10, 20, 40]
    assert report.fig11_steps(2) == [0, 1, 2]

    # N of the row is the last step of the round returned, not of the discarded rounds after it
    rounds = [0, 0, 0, 1, 1, 1, 2, 2]  # history: the start, two steps in round 0, three in 1, two in 2
    d = types.SimpleNamespace(history=[dict(round=r) for r in rounds], snapshots=[None] * len(rounds), chosen_round=1)
    assert report._last_step(d) == 5
    assert report._last_step(types.SimpleNamespace(**{**vars(d), "chosen_round": 2})) == 7
    assert report._last_step(types.SimpleNamespace(**{**vars(d), "chosen_round": None})) == 7


def test_unverified_design(design, tmp_path):
    plain = types.SimpleNamespace(**{**vars(design), "verification": None,
                                     "metrics": {k: design.metrics[k] for k in ("initial", "optimized")}})
    files = report.write_design(plain, tmp_path, figures=False)
    assert "verification.vtu" not in files and not (tmp_path / "verification.vtu").exists()
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["verification"] is None and data["verification_fixed_pose"] is None
    assert json.loads((tmp_path / "machine.json").read_text())["sensor"]["verification_height_m"] is None
