"""Reading and writing surfaces, curves and panels.

Formats (chosen by file suffix):

* Meshes through meshio: ``.obj``, ``.ply``, ``.stl``, ``.vtu``, ``.vtk``
  (triangles; quads are split). Point data is kept for ``.vtu``/``.vtk`` and
  ``.ply`` (vector data as ``name_0``, ``name_1``, ... columns in PLY; bool
  arrays as uint8, other dtypes as given); OBJ and STL store geometry only.
  Meshes are written atomically (:class:`atomic_path`).
* Control points: ``.json`` / ``.npz`` with keys

  - surface: ``type = "bspline_surface"``, ``degree = [p, q]``,
    ``knots_u`` (n_u + p + 1), ``knots_v`` (n_v + q + 1),
    ``control_points`` (n_u, n_v, 3), metres;
  - curve: ``type = "bspline_curve"``, ``degree = p``, ``knots`` (n + p + 1),
    ``control_points`` (n, d), metres.

  Knot vectors must span [0, 1] (the package's parameter domain).
* Rhino ``.3dm`` (optional, needs ``pip install rhino3dm``): non-rational
  NURBS surfaces and curves; coordinates are written as they are (y up).
* COMPAS (optional, needs ``pip install compas``): a panel from a COMPAS ``Mesh``
  (:func:`compas_panel`) or from a ``.json`` file that ``compas.json_dump`` wrote
  (one holding a ``dtype`` key), fitted as a mesh file's vertices are.
"""
from __future__ import annotations

import contextlib
import io as _io
import json
import os
import tempfile
import warnings
from pathlib import Path

import meshio
import numpy as np

from .bspline import BSplineCurve, BSplineSurface
from .curvature import mean_gaussian, normal
from .fitting import fit_curve, fit_surface, triangulate
from .panels import Panel

__all__ = [
    "MESH_FORMATS",
    "atomic_path",
    "read_mesh",
    "write_mesh",
    "write_surface",
    "read_surface",
    "write_curve",
    "read_curve",
    "load_panel",
    "compas_panel",
    "panel_from_points",
    "from_rhino",
]

MESH_FORMATS = {".obj": "obj", ".ply": "ply", ".stl": "stl", ".vtu": "vtu", ".vtk": "vtk"}
_CONTROL = (".json", ".npz", ".3dm")
_POINT_DATA = {"vtu", "vtk", "ply"}


def _umask() -> int:
    """The process's file-mode creation mask (from /proc where it says so, without changing it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class atomic_path:
    """Context manager yielding a temporary path in the folder of ``path`` that replaces ``path``
    (``os.replace``) when the block succeeds and is deleted when it raises, so a crash never
    leaves a half-written file. Creates the folder. The file gets the mode a plain ``open``
    would give it (0666 less the umask: 0644 under the usual 022), not the temporary file's 0600."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=self.path.suffix, dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            os.chmod(self.tmp, 0o666 & ~_umask())
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def _suffix(path, allowed, what):
    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"{path}: unsupported {what} format {suffix!r}, expected one of {sorted(allowed)}")
    return suffix


def read_mesh(path):
    """Read a triangle mesh.

    Returns:
      (points (n, 3) float, triangles (m, 3) int, point_data dict of arrays).
    Raises:
      FileNotFoundError for a missing file, ValueError for an unsupported,
      unreadable, empty or inconsistent mesh.
    """
    path = Path(path)
    fmt = MESH_FORMATS[_suffix(path, MESH_FORMATS, "mesh")]
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mesh file")
    log = _io.StringIO()
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            warnings.simplefilter("ignore")
            mesh = meshio.read(path, file_format=fmt)
    except (Exception, SystemExit) as err:  # meshio exits on some parse errors
        detail = " ".join((str(err) if not isinstance(err, SystemExit) else log.getvalue()).split())
        raise ValueError(f"{path}: could not read as a {fmt} mesh ({detail or type(err).__name__})") from None
    points = np.asarray(mesh.points, dtype=float)
    faces = [c.data for c in mesh.cells if c.type == "triangle"]
    faces += [c.data[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3) for c in mesh.cells if c.type == "quad"]
    tri = np.concatenate(faces).astype(np.int64) if faces else np.zeros((0, 3), np.int64)
    if len(points) == 0 or len(tri) == 0:
        raise ValueError(f"{path}: empty mesh, expected points and triangle/quad faces, found {len(points)} points and {len(tri)} faces")
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise ValueError(f"{path}: expected finite 3-D points, found shape {points.shape}")
    if tri.min() < 0 or tri.max() >= len(points):
        raise ValueError(f"{path}: face indices must lie in [0, {len(points) - 1}], found [{tri.min()}, {tri.max()}]")
    return points, tri, {k: np.asarray(v, dtype=float) for k, v in mesh.point_data.items()}  # native byte order


def write_mesh(path, points, triangles, point_data=None) -> Path:
    """Write a triangle mesh atomically; the format follows the suffix (``MESH_FORMATS``).

    Args:
        path: output file.
        points: (n, 3) vertex positions, m.
        triangles: (m, 3) vertex indices.
        point_data: name -> (n,) or (n, k) array. Kept for VTU/VTK (as given, bool as uint8)
            and PLY (the same, an (n, k) array as k columns ``name_0`` ... ``name_{k-1}``);
            OBJ and STL store geometry only.

    Returns:
        ``Path(path)``.
    """
    path = Path(path)
    fmt = MESH_FORMATS[_suffix(path, MESH_FORMATS, "mesh")]
    data = {}
    if fmt in _POINT_DATA:
        for key, val in (point_data or {}).items():
            val = np.asarray(val)
            val = val.astype(np.uint8) if val.dtype == bool else val
            if fmt == "ply" and val.ndim == 2:
                data.update({f"{key}_{i}": val[:, i] for i in range(val.shape[1])})
            else:
                data[key] = val
    mesh = meshio.Mesh(np.asarray(points, float), [("triangle", np.asarray(triangles, np.int32))], point_data=data)
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meshio.write(tmp, mesh, file_format=fmt)
    return path


# --- control-point formats -------------------------------------------------------------


def _to_dict(obj) -> dict:
    if isinstance(obj, BSplineSurface):
        return {
            "type": "bspline_surface",
            "degree": list(obj.degree),
            "knots_u": list(obj.knots[0]),
            "knots_v": list(obj.knots[1]),
            "control_points": np.asarray(obj.control_points).tolist(),
        }
    return {
        "type": "bspline_curve",
        "degree": obj.degree,
        "knots": list(obj.knots),
        "control_points": np.asarray(obj.control_points).tolist(),
    }


def _from_dict(d, path):
    kind = str(np.asarray(d.get("type", "")))
    try:
        if kind == "bspline_surface":
            deg = [int(k) for k in np.asarray(d["degree"]).ravel()]
            knots = (tuple(np.asarray(d["knots_u"], float)), tuple(np.asarray(d["knots_v"], float)))
            return BSplineSurface(np.asarray(d["control_points"], float), tuple(deg), knots)
        if kind == "bspline_curve":
            return BSplineCurve(np.asarray(d["control_points"], float), int(np.asarray(d["degree"])), tuple(np.asarray(d["knots"], float)))
    except KeyError as err:
        raise ValueError(f"{path}: missing key {err} for a {kind}") from None
    raise ValueError(f"{path}: expected type 'bspline_surface' or 'bspline_curve', found {kind!r}")


def _rhino():
    try:
        import rhino3dm
    except ImportError as err:  # optional extra
        raise ImportError("reading/writing .3dm needs the optional package rhino3dm (pip install rhino3dm)") from err
    return rhino3dm


def _write_3dm(path, obj):
    r = _rhino()
    cp = np.asarray(obj.control_points)
    if isinstance(obj, BSplineSurface):
        (p, q), (nu, nv) = obj.degree, obj.n_ctrl
        geom = r.NurbsSurface.Create(3, False, p + 1, q + 1, nu, nv)
        for knots, target in zip(obj.knots, (geom.KnotsU, geom.KnotsV)):
            for i, k in enumerate(knots[1:-1]):  # Rhino omits the two outermost knots
                target[i] = k
        for i in range(nu):
            for j in range(nv):
                geom.Points[i, j] = r.Point4d(*map(float, cp[i, j]), 1.0)
    else:
        pts = np.pad(cp, ((0, 0), (0, 3 - cp.shape[1])))
        geom = r.NurbsCurve.Create(False, obj.degree, [r.Point3d(*map(float, x)) for x in pts])
        for i, k in enumerate(obj.knots[1:-1]):
            geom.Knots[i] = k
    model = r.File3dm()
    (model.Objects.AddSurface if isinstance(obj, BSplineSurface) else model.Objects.AddCurve)(geom)
    if not model.Write(str(path), 7):
        raise ValueError(f"{path}: rhino3dm could not write the file")


def _read_3dm(path, kind):
    r = _rhino()
    model = r.File3dm.Read(str(path))
    if model is None:
        raise ValueError(f"{path}: could not read as a .3dm file")
    for o in model.Objects:
        g = o.Geometry
        if isinstance(g, r.Brep) and kind is BSplineSurface:
            g = g.Faces[0].ToNurbsSurface()
        if (kind is BSplineSurface and isinstance(g, r.NurbsSurface)) or (kind is BSplineCurve and isinstance(g, r.NurbsCurve)):
            try:
                return from_rhino(g)
            except ValueError as err:
                raise ValueError(f"{path}: {err}") from None
    raise ValueError(f"{path}: no NURBS {'surface' if kind is BSplineSurface else 'curve'} found")


def from_rhino(geometry) -> BSplineSurface | BSplineCurve:
    """The package's B-spline of a non-rational rhino3dm ``NurbsSurface`` / ``NurbsCurve`` (coordinates as
    they are; the parameter domain mapped to [0, 1]). ValueError for a rational or any other geometry."""
    r = _rhino()
    g = geometry
    if not isinstance(g, (r.NurbsSurface, r.NurbsCurve)):
        raise ValueError(f"expected a NURBS surface or curve, found {type(g).__name__}")
    if g.IsRational:
        raise ValueError("rational NURBS are not supported, expected a non-rational B-spline")
    if isinstance(g, r.NurbsSurface):
        nu, nv = g.Points.CountU, g.Points.CountV
        cp = np.array([[[g.Points[i, j].X, g.Points[i, j].Y, g.Points[i, j].Z] for j in range(nv)] for i in range(nu)])
        knots = [np.asarray(list(k), float) for k in (g.KnotsU, g.KnotsV)]
        return _normalised(cp, (g.OrderU - 1, g.OrderV - 1), knots)
    cp = np.array([[g.Points[i].X, g.Points[i].Y, g.Points[i].Z] for i in range(len(g.Points))])
    return _normalised(cp, g.Order - 1, [np.asarray(list(g.Knots), float)])


def _normalised(cp, degree, rhino_knots):
    """Package object from Rhino data: add the outer knots, map the domain to [0, 1]."""
    knots = []
    for k in rhino_knots:
        k = np.r_[k[0], k, k[-1]]
        knots.append(tuple((k - k[0]) / (k[-1] - k[0])))
    if isinstance(degree, tuple):
        return BSplineSurface(cp, degree, tuple(knots))
    return BSplineCurve(cp, degree, knots[0])


def _write_control(path, obj):
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        Path(path).write_text(json.dumps(_to_dict(obj), indent=1))
    elif suffix == ".npz":
        np.savez(path, **_to_dict(obj))
    else:
        _write_3dm(path, obj)


def _read_control(path, kind):
    path = Path(path)
    suffix = _suffix(path, _CONTROL, "control-point")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if suffix == ".3dm":
        return _read_3dm(path, kind)
    try:
        if suffix == ".json":
            data = json.loads(path.read_text())
        else:
            with np.load(path) as z:
                data = {k: z[k] for k in z.files}
    except Exception as err:
        raise ValueError(f"{path}: could not read control points ({type(err).__name__}: {err})") from None
    obj = _from_dict(data, path)
    if not isinstance(obj, kind):
        raise ValueError(f"{path}: expected a {kind.__name__}, found {type(obj).__name__}")
    return obj


# --- public surface / curve / panel I/O ------------------------------------------------


def write_surface(path, surface: BSplineSurface, edge_length: float = 0.005):
    """Write a surface: control points (.json/.npz/.3dm) or a triangle mesh.

    Meshes are sampled with `triangulate` (edges about ``edge_length`` m) and
    carry point data ``H`` (1/m), ``K`` (1/m^2), ``normal`` (unit) and the
    parameters ``u``, ``v`` where the format keeps point data.
    """
    if Path(path).suffix.lower() in _CONTROL:
        return _write_control(path, surface)
    _suffix(path, MESH_FORMATS, "surface")
    verts, faces, uv = triangulate(surface, edge_length)
    d = surface.derivatives(uv[:, 0], uv[:, 1], 2)
    H, K = mean_gaussian(d)
    data = {"H": np.asarray(H), "K": np.asarray(K), "normal": np.asarray(normal(d)), "u": uv[:, 0], "v": uv[:, 1]}
    write_mesh(path, verts, faces, data)


def read_surface(path) -> BSplineSurface:
    """Read a surface from a control-point file (.json/.npz/.3dm); for meshes use `load_panel`."""
    return _read_control(path, BSplineSurface)


def write_curve(path, curve: BSplineCurve, n_samples: int = 200):
    """Write a curve: control points (.json/.npz/.3dm) or a polyline of ``n_samples`` points (.vtu/.vtk)."""
    if Path(path).suffix.lower() in _CONTROL:
        return _write_control(path, curve)
    fmt = MESH_FORMATS[_suffix(path, {".vtu": 0, ".vtk": 0}, "curve")]
    pts = np.asarray(curve(np.linspace(0.0, 1.0, n_samples)))
    pts = np.pad(pts, ((0, 0), (0, 3 - pts.shape[1])))
    lines = np.stack([np.arange(n_samples - 1), np.arange(1, n_samples)], 1)
    meshio.write(path, meshio.Mesh(pts, [("line", lines)]), file_format=fmt)


def read_curve(path, **fit_options) -> BSplineCurve:
    """Read a curve from a control-point file, or fit one (`fit_curve`) to a .vtu/.vtk polyline."""
    if Path(path).suffix.lower() in _CONTROL:
        return _read_control(path, BSplineCurve)
    fmt = MESH_FORMATS[_suffix(path, {".vtu": 0, ".vtk": 0}, "curve")]
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    mesh = meshio.read(path, file_format=fmt)
    lines = [c.data for c in mesh.cells if c.type == "line"]
    if not lines:
        raise ValueError(f"{path}: expected a polyline of line cells, found {[c.type for c in mesh.cells]}")
    order = np.r_[lines[0][:, 0], lines[0][-1, 1]]  # assumes one chained polyline
    return fit_curve(np.asarray(mesh.points)[order], **fit_options).curve


def load_panel(path, name: str | None = None, *, n_ctrl=(8, 8), degree=(4, 4), fairness: float = 1e-6) -> Panel:
    """Load a target panel (y up, metres) from a control-point or mesh file, or a COMPAS JSON Mesh.

    Control-point files give the surface exactly. For a mesh (or a COMPAS Mesh), a B-spline is
    fitted to its vertices with `fit_surface` (normal towards +y, u along the
    footprint side closest to +x); the fit's RMS and maximum closest-point
    distances (m) are stored in ``panel.fit_rms`` and ``panel.fit_max``.
    """
    name = name or Path(path).stem
    if _is_compas_json(path):
        compas = _compas()
        try:
            obj = compas.json_load(str(path))
        except Exception as err:  # COMPAS raises its own errors for an unknown dtype or bad data
            raise ValueError(f"{path}: could not read as COMPAS JSON ({type(err).__name__}: {err})") from None
        return compas_panel(obj, name, n_ctrl=n_ctrl, degree=degree, fairness=fairness, source=Path(path).name)
    if Path(path).suffix.lower() in _CONTROL:
        return Panel(name, read_surface(path), description=f"loaded from {Path(path).name}")
    points, triangles, _ = read_mesh(path)
    _check_sheet(points, triangles, path)
    return panel_from_points(points, name, Path(path).name, n_ctrl, degree, fairness)


def _check_sheet(points, triangles, source):
    """Refuse a panel mesh that is not one sheet with an area: all its triangles of zero area, or edges
    that more than two triangles share (a fin, a doubled sheet)."""
    P = points[triangles]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    if not np.any(area > 1e-12 * float(np.ptp(points, axis=0).max()) ** 2):
        raise ValueError(f"{source}: all {len(triangles)} triangles have zero area: the mesh has no surface")
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    shared = int(np.sum(np.unique(edges, axis=0, return_counts=True)[1] > 2))
    if shared:
        raise ValueError(f"{source}: {shared} edge(s) are shared by more than two triangles (a fin or a doubled "
                         "sheet); a panel must be a single sheet")


def compas_panel(mesh, name: str | None = None, *, n_ctrl=(8, 8), degree=(4, 4), fairness: float = 1e-6,
                 source: str = "a COMPAS Mesh") -> Panel:
    """A target panel from a COMPAS ``Mesh`` (y up, metres): its vertices fitted as :func:`load_panel`
    fits a mesh file's, so the same points give the same panel as a PLY of them.

    Args:
        mesh: a ``compas.datastructures.Mesh`` (or anything with ``to_vertices_and_faces()``).
        name: the panel's name (default: the mesh's ``name``).
    Raises:
        ValueError for anything else, or a mesh without a 2-D spread of points.
    """
    if not hasattr(mesh, "to_vertices_and_faces"):
        raise ValueError(f"{source}: expected a COMPAS Mesh, found {type(mesh).__name__}")
    vertices, _ = mesh.to_vertices_and_faces()
    points = np.asarray(vertices, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or not np.all(np.isfinite(points)):
        raise ValueError(f"{source}: expected finite 3-D vertices, found shape {points.shape}")
    return panel_from_points(points, name or getattr(mesh, "name", None) or "compas_mesh", source, n_ctrl, degree,
                         fairness)


def panel_from_points(points, name: str, source: str = "points", n_ctrl=(8, 8), degree=(4, 4),
                      fairness: float = 1e-6) -> Panel:
    """A target panel fitted to (m, 3) points (y up, metres) as :func:`load_panel` fits a mesh file's
    vertices; ``source`` names where they came from in the panel's description."""
    fit = fit_surface(points, n_ctrl=n_ctrl, degree=degree, fairness=fairness)
    return Panel(
        name,
        fit.surface,
        description=f"fitted to {source} ({len(points)} vertices)",
        fit_rms=fit.rms,
        fit_max=fit.max_error,
    )


def _is_compas_json(path) -> bool:
    """Whether ``path`` is a .json file in COMPAS's format (a top-level ``dtype``), not control points."""
    path = Path(path)
    if path.suffix.lower() != ".json" or not path.is_file():
        return False
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError):
        return False  # _read_control reports it
    return isinstance(data, dict) and "dtype" in data


def _compas():
    try:
        import compas
    except ImportError as err:  # optional extra
        raise ImportError("reading a COMPAS panel needs the optional package compas (pip install compas)") from err
    return compas
