"""Machine outputs: the deflated membrane as VTU/PLY with point data, and a PNG.

Point data: ``pinned``, ``contact_curve`` (-1: free), ``displacement`` (m),
``height`` (m) and the principal membrane stresses ``stress_1``, ``stress_2``
(N/m: second Piola-Kirchhoff membrane forces of the StVK model, per face from
the principal Green strains, averaged to vertices by area).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..machine.deflate import DeflationResult
from ..machine.scene import MachineScene
from .files import atomic_path, vtk_faces, write_membrane

__all__ = ["face_membrane_stresses", "principal_membrane_stresses", "write_deflation", "render_deflation"]


def face_membrane_stresses(mesh, x, material, *, cauchy: bool = False) -> np.ndarray:
    """(m, 2) principal membrane forces per face, N/m (largest first): StVK from the principal Green strains.

    Second Piola-Kirchhoff (per unit rest length), or with ``cauchy`` the true forces per unit
    deformed length, ``s_i lambda_i / lambda_j`` with the principal stretches lambda = sqrt(1 + 2 e)."""
    Xr, X = mesh.V_rest[mesh.F], np.asarray(x)[mesh.F]
    gram = lambda P: np.einsum("fik,fjk->fij", np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], 1),
                               np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], 1))
    abar, a = gram(Xr), gram(X)
    Eg = 0.5 * np.linalg.solve(abar, a - abar)  # mixed Green strain, eigenvalues = principal strains
    e = np.sort(np.real(np.linalg.eigvals(Eg)), axis=1)[:, ::-1]
    alpha, beta = float(material.lame_alpha), float(material.lame_beta)
    S = material.h * (alpha * e.sum(1, keepdims=True) + 2 * beta * e)
    if not cauchy:
        return S
    stretch = np.sqrt(1.0 + 2.0 * e)
    return S * stretch / stretch[:, ::-1]


def principal_membrane_stresses(mesh, x, material) -> np.ndarray:
    """(n, 2) principal membrane forces, N/m (largest first): :func:`face_membrane_stresses`
    averaged to vertices by rest area."""
    s = face_membrane_stresses(mesh, x, material)
    area = _rest_areas(mesh)
    out, w = np.zeros((mesh.n_vertices, 2)), np.zeros(mesh.n_vertices)
    for c in range(3):
        np.add.at(out, mesh.F[:, c], s * area[:, None])
        np.add.at(w, mesh.F[:, c], area)
    return out / w[:, None]


def _rest_areas(mesh) -> np.ndarray:
    Xr = mesh.V_rest[mesh.F]
    return 0.5 * np.linalg.norm(np.cross(Xr[:, 1] - Xr[:, 0], Xr[:, 2] - Xr[:, 0]), axis=1)


def _point_data(scene: MachineScene, result: DeflationResult) -> dict:
    mesh = scene.mesh
    stress = principal_membrane_stresses(mesh, result.x, scene.material_model)
    return dict(pinned=result.pinned, contact_curve=result.contact_curve.astype(np.int32),
                displacement=result.x - mesh.V_rest, height=result.x[:, 1],
                stress_1=stress[:, 0], stress_2=stress[:, 1])


def write_deflation(scene: MachineScene, result: DeflationResult, out_dir, name: str = "membrane") -> list[Path]:
    """Write ``name.vtu`` and ``name.ply`` (with point data) into ``out_dir``."""
    data = _point_data(scene, result)
    out = Path(out_dir)
    return [write_membrane(out / f"{name}.{ext}", result.x, scene.mesh.F, data) for ext in ("vtu", "ply")]


def render_deflation(scene: MachineScene, result: DeflationResult, path, scalars: str = "height") -> Path:
    """Off-screen pyvista rendering of the membrane (coloured by ``scalars``) and the support pipes."""
    import pyvista as pv

    mesh = scene.mesh
    surf = pv.PolyData(result.x, vtk_faces(mesh.F))
    for k, v in _point_data(scene, result).items():
        surf.point_data[k] = np.asarray(v, dtype=float) if np.asarray(v).ndim == 1 else np.asarray(v)
    pl = pv.Plotter(off_screen=True, window_size=(1200, 900))
    pl.add_mesh(surf, scalars=scalars, cmap="viridis", smooth_shading=True,
                scalar_bar_args=dict(title=f"{scalars}"))
    for s in scene.supports:
        pl.add_mesh(pv.Spline(s.array, 200).tube(radius=s.radius), color="saddlebrown")
    pl.camera_position = [(0.9, 0.8, 1.1), (0, 0, 0), (0, 1, 0)]
    with atomic_path(path) as tmp:
        pl.screenshot(str(tmp))
    pl.close()
    return Path(path)
