"""A design's results as COMPAS data: one JSON document that ``compas.json_load`` reads back.

Needs the optional package compas (``pip install compas``). :func:`design_to_compas` turns a
:class:`~flexmold_jax.design.DesignResult` into plain COMPAS objects, :func:`write_compas`
writes them (``compas.json_dump``, atomically). Everything is in the machine frame, metres,
y up, as in the package's other outputs; a panel comes the other way with
:func:`~flexmold_jax.geometry.io.compas_panel` (a COMPAS ``Mesh``) or
:func:`~flexmold_jax.geometry.load_panel` (a COMPAS JSON file).

The document (schema ``"flexmold_jax.compas/1"``), a dict::

    {
      "schema": "flexmold_jax.compas/1",
      "membrane": Mesh,        # the verified membrane (re-simulated with the boards), or the
                               # optimised one for an unverified design; vertex attributes
                               # distance_to_target (m), height (m) and, verified, pinned,
                               # contact_curve (-1: free); mesh.attributes["state"]:
                               # "verified" / "optimized"
      "target": Mesh,          # the target panel posed as the membrane's distances measure it,
                               # vertex attribute distance_to_membrane (m)
      "boards": [Polyline] * 4,  # the board centerlines
      "frame": Frame,          # that pose, panel frame -> machine (machine = R y + t): the
                               # verification's re-fitted pose, as metrics.json's "verification"
      "transformation": Transformation,  # the same pose as a 4 x 4 matrix [[R, t], [0, 1]]
      "design_transformation": Transformation,  # the design's own pose (machine.json's "pose")
      "p_star_pa": float,      # the optimal pressure, Pa (< 0: suction)
      "metrics": {"optimized": {...}, "verification": {...} | None,
                  "verification_fixed_pose": {...} | None, "initial": {...} | None},
                               # the Table-1 metrics of metrics.json (mae_mm, max_mm, ...)
    }
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..design.metrics import distances
from .design import shown_membrane, target_faces
from .files import atomic_path, jsonable

__all__ = ["SCHEMA", "design_to_compas", "write_compas"]

SCHEMA = "flexmold_jax.compas/1"
_METRICS = ("optimized", "verification", "verification_fixed_pose", "initial")


def _compas():
    try:
        import compas
    except ImportError as err:  # optional extra
        raise ImportError("COMPAS data needs the optional package compas (pip install compas)") from err
    return compas


def _mesh(points, faces, vertex_data: dict, attributes: dict):
    from compas.datastructures import Mesh

    mesh = Mesh.from_vertices_and_faces(np.asarray(points, dtype=float).tolist(), np.asarray(faces).tolist())
    for name, values in vertex_data.items():
        values = np.asarray(values)
        for key, v in zip(mesh.vertices(), values.tolist()):
            mesh.vertex_attribute(key, name, v)
    mesh.attributes.update(jsonable(attributes))
    return mesh


def _frame(R, t):
    from compas.geometry import Frame

    R = np.asarray(R, dtype=float)
    return Frame(np.asarray(t, dtype=float).tolist(), R[:, 0].tolist(), R[:, 1].tolist())


def _transformation(R, t):
    from compas.geometry import Transformation

    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = np.asarray(R, dtype=float), np.asarray(t, dtype=float)
    return Transformation(matrix.tolist())


def design_to_compas(design) -> dict:
    """The results of ``design`` as COMPAS objects (the document of the module docstring)."""
    _compas()
    from compas.geometry import Polyline

    shown = shown_membrane(design)
    keep = ("distance_to_target", "height", "pinned", "contact_curve")
    F = np.asarray(design.scene.mesh.F)
    membrane = _mesh(shown.x, F, {k: shown.point_data[k] for k in keep if k in shown.point_data},
                     {"state": shown.state, "units": "m"})
    target = _mesh(shown.target, target_faces(shown.target),
                   {"distance_to_membrane": distances(shown.x, F, shown.target)}, {"units": "m"})
    metrics = design.metrics or {}
    return {
        "schema": SCHEMA,
        "membrane": membrane,
        "target": target,
        "boards": [Polyline(np.asarray(c, dtype=float).reshape(-1, 3).tolist()) for c in design.curves],
        "frame": _frame(*shown.pose),
        "transformation": _transformation(*shown.pose),
        "design_transformation": _transformation(design.R, design.t),
        "p_star_pa": float(design.p_star),
        "metrics": {k: jsonable(metrics.get(k)) for k in _METRICS},
    }


def write_compas(design, path) -> Path:
    """Write :func:`design_to_compas` of ``design`` as a COMPAS JSON file (atomically)."""
    compas = _compas()
    document = design_to_compas(design)
    with atomic_path(path) as tmp:
        compas.json_dump(document, str(tmp))
    return Path(path)
