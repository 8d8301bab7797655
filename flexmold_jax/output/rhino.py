"""A design as one Rhino file (``design.3dm``), and the rhino3dm geometry it is made of.

Needs the optional package rhino3dm (``pip install rhino3dm``); :func:`write_design`
writes ``design.3dm`` beside ``curves.dxf`` when it is installed. The Hops server
(:mod:`flexmold_jax.serve`) sends the same meshes and curves to Grasshopper.

``design.3dm`` (model units metres; the machine frame as everywhere in the package,
**y up**, so in Rhino's z-up views the membrane stands on its side: rotate it by
90 degrees about x to lay it flat)

======================  ==========================================================
layer                   objects
======================  ==========================================================
``BOARD_0`` ..          one board centerline each, a polyline through the design's
``BOARD_3``             centerline points (the layer names of ``curves.dxf``)
``membrane``            the verified membrane (re-simulated with these boards;
                        the optimised one for an unverified design), a mesh with
                        vertex colours by its distance to the target (viridis
                        from 0 to the panel's MAX; farther vertices, off the
                        panel, take the top colour) and user text ``state``,
                        ``colour_max_mm``, ``mae_mm``, ``max_mm``, ``p_star_pa``
``target``              the target panel (machine frame) at the pose the membrane's
                        distances are measured to (the verification's re-fitted
                        pose), a mesh
``clamp_frame``         the membrane's clamped edge, a closed rectangle of
                        width x depth at y = 0
======================  ==========================================================
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .design import shown_membrane, target_faces
from .files import atomic_path

__all__ = ["rhino_mesh", "rhino_polyline", "distance_colours", "design_meshes", "write_3dm"]

_LAYER_COLOURS = {"membrane": (90, 90, 90), "target": (200, 120, 30), "clamp_frame": (0, 0, 0)}
_BOARD_COLOURS = ((220, 40, 40), (40, 160, 40), (40, 80, 220), (200, 160, 0))


def _rhino3dm():
    try:
        import rhino3dm
    except ImportError as err:  # optional extra
        raise ImportError("writing .3dm needs the optional package rhino3dm (pip install rhino3dm)") from err
    return rhino3dm


def rhino_mesh(points, faces, colours=None):
    """A ``rhino3dm.Mesh`` of (n, 3) points (double-precision vertices) and (m, 3) triangles; optional
    (n, 3) vertex colours, 0-255."""
    r = _rhino3dm()
    mesh = r.Mesh()
    mesh.Vertices.UseDoublePrecisionVertices = True
    for p in np.asarray(points, dtype=float):
        mesh.Vertices.AddPoint3d(*map(float, p))
    for f in np.asarray(faces, dtype=np.int64):
        mesh.Faces.AddFace(*map(int, f))
    if colours is not None:
        for c in np.asarray(colours, dtype=np.int64):
            mesh.VertexColors.Add(*map(int, c))
    return mesh


def rhino_polyline(points):
    """A ``rhino3dm.PolylineCurve`` through (k, 3) points."""
    r = _rhino3dm()
    return r.PolylineCurve([r.Point3d(*map(float, p)) for p in np.asarray(points, dtype=float)])


def distance_colours(d, vmax: float | None = None) -> np.ndarray:
    """(n, 3) uint8 viridis colours of distances ``d`` (n,) on [0, vmax] (default: their maximum)."""
    from matplotlib import colormaps

    d = np.asarray(d, dtype=float)
    top = float(d.max()) if vmax is None else float(vmax)
    rgb = colormaps["viridis"](np.clip(d / max(top, 1e-12), 0.0, 1.0))[:, :3]
    return np.round(255 * rgb).astype(np.uint8)


def design_meshes(design, unit: float = 1.0):
    """The design's membrane and target as rhino3dm meshes, coordinates in model units of ``unit`` m.

    The membrane is the one the results show (:func:`~flexmold_jax.output.design.shown_membrane`: the
    verified one, else the optimised one), with vertex colours by its distance to the target
    (:func:`distance_colours` from 0 to the panel's MAX); the target is posed as that distance measures it.

    Returns:
        (membrane, its user text as (key, value) pairs ``state``, ``colour_max_mm``, ``p_star_pa``,
        ``mae_mm``, ``max_mm``; target).
    """
    shown = shown_membrane(design)
    d = shown.point_data["distance_to_target"]
    block = (design.metrics or {}).get("verification" if shown.state == "verified" else "optimized") or {}
    top = 1e-3 * block["max_mm"] if block.get("max_mm") else float(d.max())  # the panel's largest distance
    strings = [("state", shown.state), ("colour_max_mm", f"{1e3 * top:.6g}"), ("p_star_pa", float(design.p_star))]
    strings += [(k, block[k]) for k in ("mae_mm", "max_mm") if block.get(k) is not None]
    membrane = rhino_mesh(shown.x / unit, np.asarray(design.scene.mesh.F), distance_colours(d, top))
    return membrane, strings, rhino_mesh(shown.target / unit, target_faces(shown.target))


def write_3dm(design, path) -> Path:
    """Write ``design`` (a :class:`~flexmold_jax.design.DesignResult`) as one .3dm file (module docstring)."""
    r = _rhino3dm()
    model = r.File3dm()
    model.Settings.ModelUnitSystem = r.UnitSystem.Meters
    colours = {f"BOARD_{i}": _BOARD_COLOURS[i % 4] for i in range(len(design.curves))} | _LAYER_COLOURS
    layer = {}
    for name, colour in colours.items():
        lay = r.Layer()
        lay.Name = name
        lay.Color = (*colour, 255)
        layer[name] = model.Layers.Add(lay)

    def attributes(name, label, strings=()):
        a = r.ObjectAttributes()
        a.LayerIndex = layer[name]
        a.Name = label
        for key, value in strings:
            a.SetUserString(key, str(value))
        return a

    for i, c in enumerate(design.curves):
        model.Objects.AddCurve(rhino_polyline(np.asarray(c).reshape(-1, 3)), attributes(f"BOARD_{i}", f"BOARD_{i}"))
    membrane, strings, target = design_meshes(design)
    model.Objects.AddMesh(membrane, attributes("membrane", f"membrane ({dict(strings)['state']})", strings))
    model.Objects.AddMesh(target, attributes("target", "target"))
    w, dd = design.scene.membrane.width / 2, design.scene.membrane.depth / 2
    corners = [[-w, 0.0, -dd], [w, 0.0, -dd], [w, 0.0, dd], [-w, 0.0, dd], [-w, 0.0, -dd]]
    model.Objects.AddCurve(rhino_polyline(corners), attributes("clamp_frame", "clamp frame"))
    with atomic_path(path) as tmp:
        if not model.Write(str(tmp), 7):
            raise OSError(f"{path}: rhino3dm could not write the file")
    return Path(path)
