"""Result files: membranes as VTU/PLY (meshio) and JSON, written atomically.

Every writer goes through a temporary file in the target folder and
``os.replace``, so a crash never leaves a half-written result.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import meshio
import numpy as np

__all__ = ["atomic_path", "write_json", "write_membrane"]


class atomic_path:
    """Context manager yielding a temporary path that replaces ``path`` on success."""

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
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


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
    """Write a triangle mesh (n, 3) positions, m, and (m, 3) faces to VTU/PLY/OBJ/...

    Args:
        path: output file; the format follows the suffix (meshio).
        point_data: name -> (n,) or (n, k) arrays (bool arrays are stored as uint8).
    """
    data = {k: (np.asarray(v).astype(np.uint8) if np.asarray(v).dtype == bool else np.asarray(v))
            for k, v in (point_data or {}).items()}
    if Path(path).suffix.lower() == ".ply":
        data = {k: v for k, v in data.items() if v.ndim == 1}  # PLY holds scalar properties only
    mesh = meshio.Mesh(np.asarray(x, dtype=np.float64), [("triangle", np.asarray(F))], point_data=data)
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format=_format(path))
    return Path(path)


def _format(path) -> str:
    suffix = Path(path).suffix.lower()
    return {".vtu": "vtu", ".ply": "ply", ".obj": "obj", ".stl": "stl", ".vtk": "vtk"}.get(suffix, suffix[1:])
