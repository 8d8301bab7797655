"""Result files: membranes as VTU/PLY (meshio) and JSON, written atomically.

Every writer goes through a temporary file in the target folder and
``os.replace`` (:class:`~flexmold_jax.geometry.io.atomic_path`, re-exported
here), so a crash never leaves a half-written result.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..geometry.io import atomic_path, write_mesh

__all__ = ["atomic_path", "jsonable", "write_json", "write_text", "write_membrane"]


def jsonable(v):
    """``v`` with numpy/JAX values turned into floats, ints and lists (dicts and sequences walked)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, (np.generic, np.ndarray)) or hasattr(v, "__array__"):
        a = np.asarray(v)
        return a.item() if a.ndim == 0 else a.tolist()
    return v


def write_json(path, data: dict) -> Path:
    """Write ``data`` (numpy/JAX values allowed) as indented JSON."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(jsonable(data), indent=2) + "\n")
    return Path(path)


def write_text(path, text: str) -> Path:
    """Write ``text`` (a markdown table, a report) to ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_membrane(path, x, F, point_data: dict | None = None) -> Path:
    """Write a membrane: positions x (n, 3), m, and faces F (m, 3), as VTU/PLY/VTK/OBJ/STL.

    :func:`~flexmold_jax.geometry.io.write_mesh` (atomic; point data name -> (n,) or (n, k)
    arrays, kept in VTU/VTK, in PLY with (n, k) arrays as ``name_0`` ... columns)."""
    return write_mesh(path, x, F, point_data)


def vtk_faces(F) -> np.ndarray:
    """Triangles F (m, 3) as pyvista's flat face array ``[3, i, j, k, 3, ...]`` (4 m,)."""
    F = np.asarray(F)
    return np.hstack([np.full((F.shape[0], 1), 3), F]).ravel()
