"""Targets the machine itself made: the cleanest test of a design loop.

A reachable target is a membrane the machine deflated with known boards and
pressure, cropped to a panel region well inside the boards and moved by a known
rigid motion, exactly as a user would hand over a panel (a mesh in its own
frame). The boards, pressure and pose it came from are a design that reproduces
it to the accuracy of the mesh, so whatever error a design of it leaves is the
design loop's (``benchmarks/reachable.py``; docs/design.md).

:func:`quad_supports` makes boards along the sides of a quadrilateral (skewed,
twisted, sagging, with or without gaps at the corners); :func:`made_target`
deflates a scene and crops and poses its membrane; :func:`write_target_mesh`
writes the crop as a mesh file for :func:`~flexmold_jax.geometry.load_panel`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry.polyline import closest_on_polyline
from ..machine.deflate import DeflationResult, deflate
from ..machine.scene import MachineScene, Support

__all__ = ["quad_supports", "MadeTarget", "made_target", "write_target_mesh"]


def quad_supports(corners, heights, *, sag: float = 0.004, gap: float = 0.0, samples: int = 25,
                  radius: float = 0.005) -> tuple[Support, ...]:
    """Four boards along the sides of a quadrilateral.

    Board i runs from plan corner i to corner i + 1 (``corners`` (4, 2) as (x, z), m), its
    height linear between the corners' ``heights`` (4,) m and dipping by ``sag`` m at its
    middle, stopped ``gap`` m short of both corners; ``samples`` points each, bullnose
    ``radius`` m.
    """
    C, H = np.asarray(corners, float), np.asarray(heights, float)
    if C.shape != (4, 2) or H.shape != (4,):
        raise ValueError(f"corners must be (4, 2) and heights (4,), found {C.shape} and {H.shape}")
    out = []
    for i in range(4):
        a, b, ya, yb = C[i], C[(i + 1) % 4], H[i], H[(i + 1) % 4]
        L = np.linalg.norm(b - a)
        if not 0 <= 2 * gap < L:
            raise ValueError(f"gap {gap} m leaves nothing of side {i} ({L:.4f} m)")
        tau = np.linspace(gap / L, 1 - gap / L, samples)
        P = a + tau[:, None] * (b - a)
        y = ya + tau * (yb - ya) - 4 * sag * tau * (1 - tau)
        out.append(Support(tuple(map(tuple, np.stack([P[:, 0], y, P[:, 1]], 1).tolist())), radius))
    return tuple(out)


@dataclass(frozen=True)
class MadeTarget:
    """A cropped, posed membrane of the machine and the design that made it.

    Attributes:
        points: (k, 3) the cropped membrane's vertices in the panel frame, m.
        faces: (f, 3) its triangles (indices into ``points``).
        scene: the machine that made it (its supports are the true boards).
        pressure: the true pressure, Pa.
        R, t: the true pose, (3, 3) and (3,) m: machine = R panel + t.
        deflation: the machine's deflation the crop came from.
    """

    points: np.ndarray
    faces: np.ndarray
    scene: MachineScene
    pressure: float
    R: np.ndarray
    t: np.ndarray
    deflation: DeflationResult


def made_target(scene: MachineScene, *, margin: float = 0.03, half_size: float = 0.1, rotvec=(0.0, 0.0, 0.0),
                shift=(0.0, 0.0, 0.0), deflation: DeflationResult | None = None) -> MadeTarget:
    """Deflate ``scene`` at its pressure and crop and move its membrane into a panel.

    The crop keeps the faces whose vertices all lie at least ``margin`` m from every board
    centerline in plan and inside the square |x|, |z| <= ``half_size`` m; the panel frame is
    the machine frame moved by the rotation vector ``rotvec`` (rad) and then by ``shift`` (m):
    panel = A machine + shift.

    Args:
        deflation: the scene's deflation if already run (else it is run here).
    """
    res = deflate(scene) if deflation is None else deflation
    x = np.asarray(res.x)
    plan = x[:, [0, 2]]
    gap = np.min([closest_on_polyline(s.array[:, [0, 2]], plan).distance for s in scene.supports], axis=0)
    keep = (gap >= margin) & np.all(np.abs(plan) <= half_size, axis=1)
    F = scene.mesh.F[np.all(keep[scene.mesh.F], axis=1)]
    if len(F) == 0:
        raise ValueError(f"no membrane face lies {margin} m inside the boards and within {half_size} m of the centre")
    used = np.unique(F)
    index = np.full(len(x), -1)
    index[used] = np.arange(len(used))
    A, b = Rotation.from_rotvec(rotvec).as_matrix(), np.asarray(shift, float)
    return MadeTarget(x[used] @ A.T + b, index[F], scene, float(res.pressure), A.T, -A.T @ b, res)


def write_target_mesh(target: MadeTarget, path) -> None:
    """Write the target's crop (panel frame) as a triangle mesh file (PLY, OBJ, STL: by suffix)."""
    import meshio

    meshio.write(path, meshio.Mesh(target.points, [("triangle", target.faces.astype(np.int32))]))
