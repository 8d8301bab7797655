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

__all__ = ["atomic_path", "write_json", "write_membrane"]


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.generic, np.ndarray)) or hasattr(v, "__array__"):
        a = np.asarray(v)
        return a.item() if a.ndim == 0 else a.tolist()
    return v


def write_json(path, data: dict) -> Path:
    """Write ``data`` (numpy/JAX values allowed) as indented JSON."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    return Path(path)


def write_membrane(path, x, F, point_data: dict | None = None) -> Path:
    """Write a membrane: positions x (n, 3), m, and faces F (m, 3), as VTU/PLY/VTK/OBJ/STL.

    :func:`~flexmold_jax.geometry.io.write_mesh` (atomic; point data name -> (n,) or (n, k)
    arrays, kept in VTU/VTK, in PLY with (n, k) arrays as ``name_0`` ... columns)."""
    return write_mesh(path, x, F, point_data)
