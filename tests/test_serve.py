"""``flexmold serve``: the Hops server, started on loopback, asked exactly as Grasshopper's Hops asks
(GET for the components, POST /solve with rhino3dm-encoded geometry), against the command line.

One server process runs the whole module on the coarse demo mesh (one round of four steps); the
command line designs and simulates the same panel and scene in processes of its own, started at
once so that they run beside the server's work.
"""
import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import meshio
import numpy as np
import pytest
import rhino3dm

from flexmold_jax import panels
from flexmold_jax.geometry.fitting import triangulate
from flexmold_jax.geometry.io import write_surface
from flexmold_jax.machine.scene import square_supports

CONFIG = """[panel]
file = "tp1.ply"
[machine.membrane]
edge = 0.02
coarse_edge = 0.04
band_edge = 0.004
[design]
rounds = 1
max_steps = 4
[out]
figures = false
"""
SCENE_PRESSURE = -800.0


def _command(*args):
    return [sys.executable, "-m", "flexmold_jax.cli", *map(str, args)]


def _panel_mesh():
    """TP1 sampled into a triangle mesh, m: (vertices (n, 3), faces (m, 3))."""
    V, F, _ = triangulate(panels.get("TP1").surface, 0.02)
    return np.asarray(V, dtype=float), np.asarray(F, dtype=np.int64)


def _rhino_mesh(V, F):
    """The mesh as Grasshopper holds it: a rhino3dm Mesh with double-precision vertices."""
    mesh = rhino3dm.Mesh()
    mesh.Vertices.UseDoublePrecisionVertices = True
    for p in V:
        mesh.Vertices.AddPoint3d(*map(float, p))
    for f in F:
        mesh.Faces.AddFace(*map(int, f))
    return mesh


def _item(kind, value):
    """One item of a Hops input tree: the type name and its JSON (geometry through rhino3dm's Encode)."""
    return {"type": kind, "data": json.dumps(value.Encode() if hasattr(value, "Encode") else value)}


def _tree(name, *items):
    return {"ParamName": name, "InnerTree": {"{0}": list(items)} if items else {}}


def _schema(pointer, *trees, units="Meters"):
    """A solve request as Hops writes it (Resthopper.IO.Schema)."""
    return {"absolutetolerance": 0.001, "angletolerance": 1.0, "modelunits": units, "algo": None,
            "pointer": pointer, "cachesolve": False, "recursionlevel": 0, "values": list(trees),
            "warnings": [], "errors": []}


def _outputs(body):
    """{output name: [decoded items]} of a solve answer."""
    out = {}
    for tree in body["values"]:
        items = [it for branch in tree["InnerTree"].values() for it in branch]
        out[tree["ParamName"]] = [rhino3dm.CommonObject.Decode(json.loads(it["data"]))
                                  if it["type"].startswith("Rhino.Geometry.") else json.loads(it["data"]) for it in items]
    return out


def _points(geometry):
    if isinstance(geometry, rhino3dm.Mesh):
        V = geometry.Vertices
        return np.array([[q.X, q.Y, q.Z] for q in (V.Point3dAt(i) for i in range(len(V)))])
    line = geometry.TryGetPolyline()
    return np.array([[line[i].X, line[i].Y, line[i].Z] for i in range(line.Count)])


class Server:
    def __init__(self, url, log):
        self.url, self.log = url, log

    def get(self, path):
        with urllib.request.urlopen(self.url + path, timeout=30) as r:
            return r.status, r.headers["Content-Type"], json.loads(r.read())

    def post(self, path, body, timeout=300):
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, headers={"Content-Type": "application/json"})
        t0 = time.perf_counter()
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                status, text = r.status, r.read()
        except urllib.error.HTTPError as err:
            status, text = err.code, err.read()
        return status, json.loads(text), time.perf_counter() - t0

    def wait_for_log(self, text, timeout=120):
        end = time.time() + timeout
        while time.time() < end:
            if text in self.log.read_text():
                return
            time.sleep(0.2)
        raise AssertionError(f"{text!r} not in the server's log:\n{self.log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The panel (PLY and rhino3dm mesh of the same points), the config, and the command line's runs,
    started now in the background."""
    folder = tmp_path_factory.mktemp("serve")
    V, F = _panel_mesh()
    meshio.write(folder / "tp1.ply", meshio.Mesh(V, [("triangle", F)]))  # float64 vertices
    np.testing.assert_array_equal(meshio.read(folder / "tp1.ply").points, V)
    (folder / "design.toml").write_text(CONFIG)
    boards = [np.asarray(s.points) for s in square_supports(height=0.05)]
    scene = [f"pressure = {SCENE_PRESSURE!r}", "[membrane]", "edge = 0.02", "coarse_edge = 0.04", "band_edge = 0.004"]
    for b in boards:
        scene += ["[[supports]]", "points = [" + ", ".join(f"[{x!r}, {y!r}, {z!r}]" for x, y, z in b.tolist()) + "]"]
    (folder / "scene.toml").write_text("\n".join(scene) + "\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    runs = {"design": subprocess.Popen(_command("design", folder / "design.toml", "--out", folder / "cli_design",
                                                "--no-figures", "--quiet"), env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, text=True),
            "simulate": subprocess.Popen(_command("simulate", folder / "scene.toml", "--out", folder / "cli_scene"),
                                         env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)}
    yield dict(folder=folder, V=V, F=F, mesh=_rhino_mesh(V, F), boards=boards, runs=runs)
    for proc in runs.values():
        proc.kill()
        proc.wait()


def _finished(work, name):
    proc = work["runs"][name]
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-3000:]
    return work["folder"] / f"cli_{'design' if name == 'design' else 'scene'}"


@pytest.fixture(scope="module")
def server(work):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = work["folder"] / "server.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen(_command("serve", work["folder"] / "design.toml", "--port", port,
                                         "--out", work["folder"] / "served"),
                                stdout=fh, stderr=subprocess.STDOUT, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    srv = Server(f"http://127.0.0.1:{port}", log)
    try:
        end = time.time() + 120
        while True:
            try:
                srv.get("/")
                break
            except OSError:
                assert proc.poll() is None and time.time() < end, log.read_text()[-3000:]
                time.sleep(0.3)
        yield srv
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_component_listing_is_what_hops_reads(server):
    status, kind, listing = server.get("/")
    assert status == 200 and "json" in kind  # Hops takes a URL for a server when it answers JSON
    io = {c["Name"]: ([(i["Name"], i["ParamType"], i["AtMost"]) for i in c["Inputs"]],
                      [(o["Name"], o["ParamType"]) for o in c["Outputs"]]) for c in listing}
    assert io == {
        "check": ([("Panel", "Geometry", 1)], [("Fits", "Boolean"), ("Problems", "Text"), ("Report", "Text")]),
        "design": ([("Panel", "Geometry", 1), ("Rounds", "Integer", 1), ("MaxSteps", "Integer", 1)],
                   [("Boards", "Curve"), ("Membrane", "Mesh"), ("Target", "Mesh"), ("Pressure", "Number"),
                    ("MAE", "Number"), ("MAX", "Number"), ("Metrics", "Text")]),
        "simulate": ([("Boards", "Curve", 2147483647), ("Pressure", "Number", 1)],
                     [("Membrane", "Mesh"), ("Contact", "Integer"), ("Centre", "Number"), ("Summary", "Text")])}
    status, _, one = server.get("/design")  # the component's own URL, which Hops asks first
    assert status == 200 and one["Uri"] == "/design"
    assert {i["Name"]: i.get("Default") for i in one["Inputs"]} == {"Panel": None, "Rounds": 1, "MaxSteps": 4}


def test_design_matches_the_command_line_and_refuses_a_second(server, work):
    request = _schema("design", _tree("Panel", _item("Rhino.Geometry.Mesh", work["mesh"])),
                      _tree("Rounds", _item("System.Int32", 1)), _tree("MaxSteps", _item("System.Int32", 4)))
    answer = {}
    first = threading.Thread(target=lambda: answer.update(zip(("status", "body", "s"), server.post("/solve", request))))
    first.start()
    server.wait_for_log("design 1: started")
    status, body, seconds = server.post("/solve", request)  # while the first design runs
    assert status == 409 and seconds < 5 and not body["values"]
    assert "busy" in body["errors"][0] and "design 1" in body["errors"][0]
    status, body, seconds = server.post("/solve", b'{"pointer": "design", "values": [')  # malformed, meanwhile
    assert status == 400 and seconds < 5 and "not JSON" in body["errors"][0]
    first.join(timeout=600)
    assert answer["status"] == 200 and answer["body"]["errors"] == [], answer
    out = _outputs(answer["body"])

    cli = _finished(work, "design")
    rows = np.loadtxt(cli / "curves.csv", delimiter=",", skiprows=1)
    metrics = json.loads((cli / "metrics.json").read_text())
    assert len(out["Boards"]) == 4
    gap = max(float(np.abs(_points(b) - rows[rows[:, 0] == i][:, 2:]).max()) for i, b in enumerate(out["Boards"]))
    print(f"Hops design vs CLI: boards differ by {gap:.3g} m; p* {out['Pressure'][0]!r} vs {metrics['p_star_pa']!r} Pa")
    assert gap <= 1e-9
    assert out["Pressure"][0] == pytest.approx(metrics["p_star_pa"], rel=1e-12)
    assert out["MAE"][0] == pytest.approx(metrics["verification"]["mae_mm"], rel=1e-9)
    assert out["MAX"][0] == pytest.approx(metrics["verification"]["max_mm"], rel=1e-9)
    membrane = meshio.read(cli / "verification.vtu")
    np.testing.assert_allclose(_points(out["Membrane"][0]), membrane.points, rtol=0, atol=1e-9)
    assert out["Membrane"][0].VertexColors.Count == len(membrane.points)  # coloured by distance
    # the target as the verification poses it: a rigid motion of the panel-frame points the CLI wrote
    panel_xyz = meshio.read(cli / "target.vtu").point_data["panel_xyz"]
    posed = _points(out["Target"][0])
    a, b = panel_xyz - panel_xyz.mean(0), posed - posed.mean(0)
    U, _, Wt = np.linalg.svd(a.T @ b)
    R = (U @ Wt).T
    assert np.linalg.det(R) > 0 and np.abs(a @ R.T - b).max() < 1e-9
    assert json.loads(out["Metrics"][0])["p_star_pa"] == metrics["p_star_pa"]
    log = server.log.read_text()
    assert "design 1: round 1 of 1, step" in log and "design 1: p* =" in log  # progress in the server's log
    assert (work["folder"] / "served" / "design-1" / "curves.dxf").is_file()  # --out: the design's files


def test_check_matches_the_command_line_in_any_model_units(server, work):
    write_surface(work["folder"] / "tp1.3dm", panels.get("TP1").surface)  # TP1 as a NURBS surface in Rhino
    brep = rhino3dm.Brep.CreateFromSurface(rhino3dm.File3dm.Read(str(work["folder"] / "tp1.3dm")).Objects[0].Geometry)
    cli = subprocess.run(_command("panels", "--check", work["folder"] / "tp1.ply", "TP1", "--json"),
                         capture_output=True, text=True, timeout=300, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert cli.returncode == 0, cli.stderr
    reports = []
    for geometry, row in zip((_item("Rhino.Geometry.Mesh", work["mesh"]), _item("Rhino.Geometry.Brep", brep)),
                             json.loads(cli.stdout)):
        status, body, _ = server.post("/solve", _schema("check", _tree("Panel", geometry)))
        assert status == 200, body
        out = _outputs(body)
        assert out["Fits"] == [True] and out["Problems"] == []
        report = json.loads(out["Report"][0])
        assert report.keys() == row.keys() and report["problems"] == row["problems"] == []
        for key in sorted(set(row) - {"name", "problems"}):
            np.testing.assert_allclose(np.asarray(report[key], dtype=float), np.asarray(row[key], dtype=float),
                                       rtol=1e-9, atol=0, err_msg=f"{row['name']}: {key}")
        reports.append(report)
    mm = _rhino_mesh(work["V"] * 1e3, work["F"])  # the same panel in a millimetre document
    status, body, _ = server.post("/solve", _schema("check", _tree("Panel", _item("Rhino.Geometry.Mesh", mm)),
                                                     units="Millimeters"))
    assert status == 200
    in_mm = json.loads(_outputs(body)["Report"][0])
    for key in ("K_min", "K_max", "weingarten_rms_mm", "h0_mm"):
        assert in_mm[key] == pytest.approx(reports[0][key], rel=1e-6), key


def test_simulate_matches_the_command_line(server, work):
    curves = []
    for b in work["boards"]:
        curves.append(_item("Rhino.Geometry.PolylineCurve",
                            rhino3dm.PolylineCurve([rhino3dm.Point3d(*map(float, p)) for p in b])))
    status, body, _ = server.post("/solve", _schema("simulate", _tree("Boards", *curves),
                                                    _tree("Pressure", _item("System.Double", SCENE_PRESSURE))))
    assert status == 200, body
    out = _outputs(body)
    cli = _finished(work, "simulate")
    summary = json.loads((cli / "summary.json").read_text())
    x = meshio.read(cli / "membrane.vtu").points
    gap = float(np.abs(_points(out["Membrane"][0]) - x).max())
    print(f"Hops simulate vs CLI: membranes differ by {gap:.3g} m; contact {out['Contact']} vs "
          f"{summary['contact_vertices_per_support']}")
    assert gap <= 1e-9
    assert out["Contact"] == [summary["contact_vertices_per_support"][str(i)] for i in range(4)]
    assert out["Centre"][0] == pytest.approx(summary["centre_height_m"], abs=1e-12)


def test_bad_requests_get_a_hops_error_and_the_server_goes_on(server, work):
    far = _rhino_mesh(work["V"] * 5, work["F"])  # a panel five times TP1's size: its boards leave the machine
    cases = {
        "bad panel": _schema("design", _tree("Panel", _item("Rhino.Geometry.Mesh", far)), _tree("Rounds"),
                             _tree("MaxSteps")),
        "not JSON": b"this is not a Hops request",
        "unknown component": _schema("optimise"),
        "corrupt geometry": _schema("check", _tree("Panel", {"type": "Rhino.Geometry.Mesh",
                                                             "data": json.dumps({"version": 10000, "data": "AAAA"})})),
        "a curve for a panel": _schema("check", _tree("Panel", _item(
            "Rhino.Geometry.PolylineCurve", rhino3dm.PolylineCurve([rhino3dm.Point3d(0, 0, 0), rhino3dm.Point3d(1, 0, 0)])))),
        "unknown units": _schema("check", _tree("Panel", _item("Rhino.Geometry.Mesh", work["mesh"])), units="Furlongs"),
        "no boards": _schema("simulate", _tree("Boards"), _tree("Pressure")),
    }
    for name, request in cases.items():
        status, body, seconds = server.post("/solve", request)
        print(f"{name}: HTTP {status} in {seconds:.2f} s: {body['errors']}")
        assert status == 400 and seconds < 5, (name, body)
        assert body["values"] == [] and len(body["errors"]) == 1 and body["errors"][0], name
    assert "cannot make this panel" in server.post("/solve", cases["bad panel"])[1]["errors"][0]
    status, _, listing = server.get("/")
    assert status == 200 and len(listing) == 3
    status, body, _ = server.post("/solve", _schema("check", _tree("Panel", _item("Rhino.Geometry.Mesh", work["mesh"]))))
    assert status == 200 and _outputs(body)["Fits"] == [True]
