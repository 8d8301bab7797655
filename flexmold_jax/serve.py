"""The Grasshopper endpoint: ``flexmold serve``, a Hops server that checks, designs and simulates panels.

Hops (McNeel's Grasshopper component that calls functions over HTTP) lists a server's
components with a GET on their URL and runs one with a POST to ``/solve`` whose body names it
(``"pointer"``) and carries the inputs as rhino3dm-encoded geometry. ``flexmold serve`` declares
its components with ghhops-server (``pip install "flexmold_jax[hops]"``), which also writes the
listing and the outputs, and reads the requests on a threaded HTTP server of its own (ghhops's
built-in one drops a request whose body is not JSON without an answer, fails on an input left
empty and prints every input), so that every request ends with an answer:

==============  ===================================================  =====================================
component       inputs                                               outputs
==============  ===================================================  =====================================
``/check``      Panel (mesh, surface or one-face brep)               Fits, Problems, Report (JSON)
``/design``     Panel, Rounds, MaxSteps                              Boards (4 polylines), Membrane (mesh
                                                                     coloured by distance), Target,
                                                                     Pressure (p*, Pa), MAE, MAX (mm),
                                                                     Metrics (JSON)
``/simulate``   Boards (curves), Pressure (Pa)                       Membrane, Contact (vertices per
                                                                     board), Centre (height), Summary
==============  ===================================================  =====================================

* ``/check`` is ``flexmold panels --check`` (:func:`~flexmold_jax.design.screen.check_panel`).
* ``/design`` is ``flexmold design`` with the panel from Grasshopper: the server's config (its
  ``[machine]`` and ``[design]`` tables; default the recommended settings) with Rounds and
  MaxSteps from the component. A panel that the check refuses is refused before any simulation.
* ``/simulate`` deflates the machine of the server's config onto the given boards (the
  membrane's fine bands placed on them) at the given pressure, as ``flexmold simulate`` does a
  scene whose ``[[supports]]`` are these boards and whose ``membrane.band_lines`` follow them.

Geometry: the machine frame of the whole package, **y up**, in the Rhino document's model units
(the request's ``modelunits``: millimetres, centimetres, metres, inches or feet; metres when a
request names none). A mesh panel is fitted as a mesh file is (``load_panel``); a surface is
used as it is. A board that is not a polyline is sampled at ``curve_samples`` parameters.

One run (a design or a simulation) at a time: a second is refused at once with a message that
names the run in progress. Its progress goes to the server's log (after every step, from the
design's checkpoint). A malformed request, an unknown component, a bad input or a panel the
machine cannot make is answered with a Hops error (``{"values": [], "errors": [message]}``, HTTP
400; 409 while busy; 500 when the run itself fails), and the server goes on serving.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import tempfile
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from .config import ConfigError, read_toml
from .design import DesignOptions, design_mold
from .design.screen import check_panel
from .experiment import design_options_from_dict, machine_from_dict, summarize_design
from .geometry.io import from_rhino, panel_from_points
from .geometry.panels import Panel
from .machine import deflate, height_at
from .machine.scene import MachineScene, Support
from .output import write_design
from .output.rhino import design_meshes, rhino_mesh, rhino_polyline

__all__ = ["UNITS", "HopsApp", "load_serve_config", "make_server", "serve"]

log = logging.getLogger("flexmold.serve")

UNITS = {"Millimeters": 1e-3, "Centimeters": 1e-2, "Decimeters": 0.1, "Meters": 1.0, "Inches": 0.0254,
         "Feet": 0.3048}
"""Metres per model unit for the Rhino unit systems a request may name (``modelunits``)."""


class RequestError(ValueError):
    """A request the server cannot run (HTTP 400)."""


class Busy(RuntimeError):
    """A second run while one is in progress (HTTP 409)."""


def load_serve_config(path) -> tuple[MachineScene, DesignOptions]:
    """The machine and design options of a design config (its ``[machine]`` and ``[design]`` tables;
    ``[panel]`` and ``[out]`` are allowed and not used), strictly as ``flexmold design`` reads them."""
    path = Path(path)
    data = read_toml(path)
    allowed = {"panel", "machine", "design", "out"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{path.name}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")
    for key in ("machine", "design"):
        if not isinstance(data.get(key, {}), dict):
            raise ConfigError(f"{path.name}.{key}: expected a table, found {data[key]!r}")
    machine = machine_from_dict(data.get("machine", {}), f"{path.name}.machine")
    return machine, design_options_from_dict(data.get("design", {}), f"{path.name}.design")


@dataclasses.dataclass(frozen=True)
class _Component:
    name: str
    description: str
    inputs: tuple
    outputs: tuple
    run: object  # run(scale, *inputs) -> tuple of outputs; scale: metres per model unit


class _Progress(threading.Thread):
    """Logs a running design's progress from its checkpoint file, which it rewrites after every step."""

    def __init__(self, path: Path, label: str, rounds: int, max_steps: int, every: float = 1.0):
        super().__init__(daemon=True)
        self.path, self.label, self.every = path, label, every
        self.rounds, self.max_steps = rounds, max_steps
        self.done = threading.Event()
        self.t0 = time.perf_counter()

    def run(self):
        seen = None
        while not self.done.wait(self.every):
            try:
                stamp = self.path.stat().st_mtime_ns
                if stamp == seen:
                    continue
                seen = stamp
                with np.load(self.path, allow_pickle=False) as z:
                    meta = json.loads(str(z["meta"]))
            except (OSError, ValueError, KeyError):  # not written yet, or replaced while read
                continue
            last = (meta.get("history") or [{}])[-1]
            D = f", D = {last['D']:.4g} m^2" if last.get("D") is not None else ""
            log.info("%s: round %d of %d, step %d of %d%s (%.0f s)", self.label, meta["round"] + 1, self.rounds,
                     meta["step"], self.max_steps, D, time.perf_counter() - self.t0)


class HopsApp:
    """The server's components, declared with ghhops-server, and how a request runs them.

    Args:
        machine: the machine of every design and simulation, without supports (a design config's ``[machine]``).
        options: the design options (Rounds and MaxSteps come from each request).
        out: a folder; when given, each design's files (``write_design``, no figures) go to
            ``out/design-N`` (N counts the server's runs).
    """

    def __init__(self, machine: MachineScene | None = None, options: DesignOptions | None = None, out=None):
        import ghhops_server as hs

        logging.getLogger().setLevel(logging.WARNING)  # ghhops's import set the root logger to DEBUG
        self.machine = machine or MachineScene()
        self.options = options or DesignOptions()
        self.out = None if out is None else Path(out)
        self.hops = hs.Hops()  # the component registry, metadata and rhino3dm (de)serialisation
        self._lock = threading.Lock()
        self._running: tuple[str, float] | None = None
        self._count = 0
        self.components = {c.name: c for c in self._declare(hs)}
        for c in self.components.values():
            self.hops.component(rule=f"/{c.name}", name=c.name, nickname=c.name, description=c.description,
                                category="flexmold", subcategory="mold", inputs=list(c.inputs),
                                outputs=list(c.outputs))(functools.partial(c.run, 1.0))

    def _declare(self, hs):
        P = hs.HopsParamAccess
        panel = _geometry_param(hs)("Panel", "P", "the target panel: a mesh, a surface or a one-face brep (y up)")
        o = self.options
        return (
            _Component("check", "can the machine make this panel? (curvature, Weingarten fit, initial boards)",
                       (panel,),
                       (hs.HopsBoolean("Fits", "F", "whether the machine can start this design"),
                        hs.HopsString("Problems", "Pr", "why not", access=P.LIST),
                        hs.HopsString("Report", "R", "the check as JSON (flexmold panels --check --json)")),
                       self.check),
            _Component("design", "design the four boards, the pressure p* and the pose for a panel", (
                panel,
                hs.HopsInteger("Rounds", "N", "design rounds", default=o.rounds),
                hs.HopsInteger("MaxSteps", "S", "local-global steps per round", default=o.max_steps)), (
                hs.HopsCurve("Boards", "B", "the four board centerlines", access=P.LIST),
                hs.HopsMesh("Membrane", "M", "the verified membrane, coloured by its distance to the target"),
                hs.HopsMesh("Target", "T", "the target panel, posed on the verified membrane"),
                hs.HopsNumber("Pressure", "p", "the optimal pressure p*, Pa (< 0: suction)"),
                hs.HopsNumber("MAE", "MAE", "the verified mean distance to the target, mm"),
                hs.HopsNumber("MAX", "MAX", "the verified largest distance to the target, mm"),
                hs.HopsString("Metrics", "J", "the design's summary as JSON")),
                self.design),
            _Component("simulate", "deflate the machine onto given boards at a pressure", (
                hs.HopsCurve("Boards", "B", "the board centerlines", access=P.LIST),
                hs.HopsNumber("Pressure", "p", "the pressure, Pa (< 0: suction)", default=self.machine.pressure)), (
                hs.HopsMesh("Membrane", "M", "the deflated membrane"),
                hs.HopsInteger("Contact", "C", "membrane vertices in contact, per board", access=P.LIST),
                hs.HopsNumber("Centre", "h", "the membrane's height at the centre"),
                hs.HopsString("Summary", "J", "the simulation's summary as JSON")),
                self.simulate),
        )

    # -- requests ---------------------------------------------------------------------------------

    def query(self, uri: str) -> tuple[int, str]:
        """(HTTP status, JSON body) of a GET: one component's metadata, or the list of all (``/``)."""
        ok, body = self.hops.query(uri=uri)
        return (200, body) if ok else (404, _errors(f"no component at {uri}; the components are "
                                                    f"{['/' + n for n in self.components]}"))

    def solve(self, uri: str, payload: bytes) -> tuple[int, str]:
        """(HTTP status, JSON body) of a POST to ``/solve`` (or to a component's URL): the outputs, or a
        Hops error message."""
        try:
            comp, inputs, scale = self._parse(uri, payload)
            values = comp.run(scale, *inputs)
            outputs = [param.from_result(v) for param, v in zip(comp.outputs, values)]
            return 200, json.dumps({"values": outputs, "errors": [], "warnings": []})
        except Busy as err:
            log.info("refused: %s", err)
            return 409, _errors(str(err))
        except (ValueError, ConfigError) as err:  # RequestError, a bad panel, options out of range
            log.info("refused: %s", _one_line(err))
            return 400, _errors(_one_line(err))
        except Exception as err:  # the run failed (e.g. a deflation did not converge)
            log.exception("run failed")
            return 500, _errors(f"{type(err).__name__}: {_one_line(err)}")

    def _parse(self, uri, payload):
        try:
            data = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as err:
            raise RequestError(f"the request is not JSON ({err})") from None
        if not isinstance(data, dict) or not isinstance(data.get("values", []), list):
            raise RequestError('expected a JSON object {"pointer": COMPONENT, "values": [input trees]}')
        pointer = str(data.get("pointer") or "") if uri.rstrip("/") in ("", "/solve") else uri
        name = pointer.rstrip("/").rsplit("/", 1)[-1]
        if name not in self.components:
            raise RequestError(f"unknown component {pointer!r}; expected one of {sorted(self.components)}")
        units = data.get("modelunits") or "Meters"
        if units not in UNITS:
            raise RequestError(f"model units {units!r} are not supported; use one of {sorted(UNITS)}")
        comp = self.components[name]
        trees = {}
        for tree in data.get("values", []):
            if not isinstance(tree, dict) or not isinstance(tree.get("InnerTree", {}), dict):
                raise RequestError(f"expected input trees {{\"ParamName\", \"InnerTree\"}}, found {tree!r:.80}")
            trees[tree.get("ParamName")] = tree.get("InnerTree") or {}
        unknown = sorted(map(str, set(trees) - {p.name for p in comp.inputs}))
        if unknown:
            raise RequestError(f"{name}: unknown input(s) {unknown}; expected {[p.name for p in comp.inputs]}")
        inputs = []
        for param in comp.inputs:
            items = [_decode(param.name, item) for branch in trees.get(param.name, {}).values() for item in branch]
            if param.access.name == "LIST":
                inputs.append(items)
            elif len(items) > 1:
                raise RequestError(f"{name}: input {param.name} takes one item, found {len(items)}")
            else:
                inputs.append(items[0] if items else None)
        return comp, inputs, UNITS[units]

    # -- the components -----------------------------------------------------------------------------

    def check(self, scale, geometry):
        """``/check``: :func:`~flexmold_jax.design.screen.check_panel` of the panel on the server's machine."""
        report = check_panel(self._panel(geometry, scale), self.machine, self.options).as_dict()
        return report["fits"], list(report["problems"]), json.dumps(report)

    def design(self, scale, geometry, rounds, max_steps):
        """``/design``: the panel designed with the server's options (Rounds, MaxSteps from the request)."""
        panel = self._panel(geometry, scale)
        opts = dataclasses.replace(self.options, rounds=_count("Rounds", rounds, self.options.rounds, 1),
                                   max_steps=_count("MaxSteps", max_steps, self.options.max_steps, 0), progress=False)
        scene = self.machine
        problems = check_panel(panel, scene, opts).problems
        if problems:
            raise ValueError("the machine cannot make this panel: " + "; ".join(problems))
        with self._run("design") as label:
            log.info("%s: the panel (%s) passes the check; now the Weingarten start, a deflation and p*, then %d "
                     "round(s) of at most %d steps", label, panel.description, opts.rounds, opts.max_steps)
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory(prefix="flexmold-serve-") as tmp:
                watch = _Progress(Path(tmp) / "checkpoint.npz", label, opts.rounds, opts.max_steps)
                watch.start()
                try:
                    design = design_mold(panel, scene, opts, checkpoint=watch.path)
                finally:
                    watch.done.set()
            seconds = time.perf_counter() - t0
        summary = summarize_design(design, panel.name, seconds)
        ver = design.metrics.get("verification") or design.metrics["optimized"]
        log.info("%s: p* = %.1f Pa, MAE %.4f mm, MAX %.4f mm, %.1f s", label, design.p_star, ver["mae_mm"],
                 ver["max_mm"], seconds)
        if self.out is not None:
            folder = self.out / label.replace(" ", "-")
            summary["files"] = {k: str(v) for k, v in write_design(design, folder, figures=False).items()}
        membrane, _, target = design_meshes(design, scale)
        boards = [rhino_polyline(np.asarray(c, dtype=float) / scale) for c in design.curves]
        return (boards, membrane, target, float(design.p_star), float(ver["mae_mm"]), float(ver["max_mm"]),
                json.dumps(summary))

    def simulate(self, scale, curves, pressure):
        """``/simulate``: the server's machine deflated onto ``curves`` at ``pressure`` (Pa)."""
        if not curves:
            raise RequestError("simulate: give the board centerlines (Boards)")
        p = self.machine.pressure if pressure is None else float(pressure)
        supports = tuple(Support(tuple(map(tuple, (_polyline(c, self.options.curve_samples) * scale).tolist())))
                         for c in curves)
        scene = dataclasses.replace(self.machine, supports=supports, pressure=p)  # its bands placed on them
        with self._run("simulation") as label:
            log.info("%s: %d boards, p = %g Pa, %d membrane vertices", label, len(supports), p, scene.mesh.n_vertices)
            res = deflate(scene, p=p)
        F = np.asarray(scene.mesh.F)
        centre = float(height_at(res.x, F, np.zeros((1, 2)))[0])
        contact = [int(np.sum(res.contact_curve == i)) for i in range(len(supports))]
        summary = dict(converged=bool(res.solution.converged), pressure_pa=float(res.pressure),
                       inflate_pressure_pa=float(res.inflate_pressure), n_vertices=int(scene.mesh.n_vertices),
                       contact_vertices_per_support=contact, centre_height_m=centre, timings_s=res.timings)
        log.info("%s: %d contact vertices, centre height %.2f mm", label, sum(contact), 1e3 * centre)
        return rhino_mesh(np.asarray(res.x) / scale, F), contact, centre / scale, json.dumps(summary)

    # -- helpers ----------------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _run(self, what: str):
        """Hold the one-run lock for run ``what`` (yields its label, "WHAT N"); :class:`Busy` at once if
        another run holds it."""
        if not self._lock.acquire(blocking=False):
            label, since = self._running
            raise Busy(f"the server is busy: {label} is running ({time.time() - since:.0f} s so far); it runs one "
                       "design or simulation at a time, so send this one again when that one has finished")
        try:
            self._count += 1
            label = f"{what} {self._count}"
            self._running = (label, time.time())
            log.info("%s: started", label)
            yield label
        finally:
            self._running = None
            self._lock.release()

    def _panel(self, geometry, scale) -> Panel:
        import rhino3dm as r

        if geometry is None:
            raise RequestError("give a panel (Panel: a mesh, a surface or a one-face brep)")
        if isinstance(geometry, r.Mesh):
            V = geometry.Vertices
            points = np.array([[q.X, q.Y, q.Z] for q in (V.Point3dAt(i) for i in range(len(V)))], dtype=float)
            return panel_from_points(points * scale, "hops_panel", "a Grasshopper mesh")
        if isinstance(geometry, r.Brep):
            if len(geometry.Faces) != 1:
                raise ValueError(f"Panel: expected a one-face brep, found {len(geometry.Faces)} faces")
            geometry = geometry.Faces[0].ToNurbsSurface()
        elif isinstance(geometry, r.Surface) and not isinstance(geometry, r.NurbsSurface):
            geometry = geometry.ToNurbsSurface()
        if not isinstance(geometry, r.NurbsSurface):
            raise ValueError(f"Panel: expected a mesh, a surface or a one-face brep, found {type(geometry).__name__}")
        surface = from_rhino(geometry)
        surface = dataclasses.replace(surface, control_points=np.asarray(surface.control_points) * scale)
        return Panel("hops_panel", surface, description="a Grasshopper surface")


def _geometry_param(hs):
    """ghhops's parameter for a Grasshopper Geometry input (a mesh, surface or brep)."""

    class HopsGeometry(hs.HopsMesh):
        param_type = "Geometry"
        result_type = "Rhino.Geometry.GeometryBase"

    return HopsGeometry


def _decode(name: str, item) -> object:
    """One item of a Hops input tree ({"type", "data"}): geometry through rhino3dm, numbers and text as they are."""
    import rhino3dm

    if not isinstance(item, dict) or not isinstance(item.get("type"), str):
        raise RequestError(f"input {name}: expected items {{\"type\", \"data\"}}, found {item!r:.80}")
    kind, raw = item["type"], item.get("data")
    try:
        value = json.loads(raw) if isinstance(raw, str) else raw
    except ValueError:
        raise RequestError(f"input {name}: the {kind} data is not JSON") from None
    if kind.startswith("Rhino.Geometry."):
        try:
            geometry = rhino3dm.CommonObject.Decode(value) if isinstance(value, dict) else None
        except Exception:  # rhino3dm raises its own errors for a corrupt archive
            geometry = None
        if geometry is None:
            raise RequestError(f"input {name}: could not decode the {kind}")
        return geometry
    if kind in ("System.Double", "System.Int32", "System.Boolean", "System.String"):
        return value
    raise RequestError(f"input {name}: unsupported type {kind}")


def _count(name, value, default, least) -> int:
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or value < least:
        raise ValueError(f"{name} must be a whole number >= {least}, found {value!r}")
    return int(value)


def _polyline(curve, samples: int) -> np.ndarray:
    """(k, 3) points of a rhino3dm curve: its vertices if it is a polyline, else ``samples`` uniform parameters."""
    if curve.IsPolyline():
        line = curve.TryGetPolyline()
        return np.array([[line[i].X, line[i].Y, line[i].Z] for i in range(line.Count)], dtype=float)
    d = curve.Domain
    return np.array([[q.X, q.Y, q.Z] for q in (curve.PointAt(t) for t in np.linspace(d.T0, d.T1, samples))])


def _errors(message: str) -> str:
    return json.dumps({"values": [], "errors": [message], "warnings": []})


def _one_line(err) -> str:
    return " ".join((str(err) or type(err).__name__).split())


class _Handler(BaseHTTPRequestHandler):
    """GET: component metadata; POST: a solve; every request gets a JSON answer (never a hung one)."""

    server_version = "flexmold-hops"
    timeout = 60  # s without a byte from the client: the request is answered with an error

    def do_GET(self):
        self._send(*self.server.app.query(self.path.split("?")[0]))

    def do_HEAD(self):
        self._send(200, "")

    def do_POST(self):
        try:
            length = int(self.headers.get("Content-Length") or 0)
            if length < 0:
                raise ValueError(length)
            payload = self.rfile.read(length)
        except ValueError:
            return self._send(411, _errors("the request needs a Content-Length"))
        except TimeoutError:
            return self._send(408, _errors(f"the request body did not arrive within {self.timeout} s"))
        self._send(*self.server.app.solve(self.path.split("?")[0], payload))

    def _send(self, status: int, body: str):
        data = body.encode("utf-8")
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        if self.command != "HEAD":
            try:
                self.wfile.write(data)
            except (BrokenPipeError, ConnectionResetError):  # the client gave up waiting
                log.info("%s left before the answer (HTTP %d)", self.address_string(), status)

    def log_message(self, format, *args):
        log.info("%s %s", self.address_string(), format % args)


def make_server(app: HopsApp, host: str = "127.0.0.1", port: int = 5000) -> ThreadingHTTPServer:
    """A threaded HTTP server of ``app`` on ``host:port`` (not started: ``serve_forever()``; port 0: any free one)."""
    server = ThreadingHTTPServer((host, port), _Handler)
    server.daemon_threads = True
    server.app = app
    return server


def serve(config=None, host: str = "127.0.0.1", port: int = 5000, out=None) -> None:
    """``flexmold serve``: run the Hops server until interrupted (logging to stderr)."""
    machine, options = (None, None) if config is None else load_serve_config(config)
    logging.basicConfig(format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    app = HopsApp(machine, options, out)
    log.setLevel(logging.INFO)
    server = make_server(app, host, port)
    log.info("serving %s on http://%s:%d/ (components %s; designs of %d rounds, at most %d steps each)",
             "the recommended settings" if config is None else config, host, server.server_address[1],
             ", ".join("/" + n for n in app.components), app.options.rounds, app.options.max_steps)
    try:
        server.serve_forever()
    finally:
        server.server_close()
