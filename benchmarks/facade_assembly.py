"""The designed facade put back together: the nine verified membranes on the design surface, and its seams.

    python benchmarks/facade_assembly.py OUT [--results benchmarks/results/facade]

``OUT`` is the folder of ``flexmold facade experiments/configs/facade.toml --out OUT``. For each
panel P1..P9 it reads the verified membrane (``OUT/<panel>/verification.vtu``, machine frame) and
the design pose (``metrics.json``), re-fits the pose to the verified membrane exactly as the design
did (3-DOF point-to-plane ICP from the design pose, :func:`flexmold_jax.design.icp_pose`, the pose
its verified metrics are measured at), and carries the membrane into facade coordinates by the
inverse pose and the panel's ``offset``. Writes into ``--results``:

* ``assembled.png``: the design surface (height) beside the nine verified membranes, each cropped
  to its panel's footprint and coloured by its distance to the design surface (Fig. 1 style,
  rendered off-screen);
* ``seams.json`` / ``seams.md``: along every edge two neighbouring panels share, sampled at 41
  points on the design surface, the distance between the two verified membranes' closest points
  (mean, max, mm) and the angle between their normals there (mean, max, degrees).

The paper designs each panel alone; the seams say what that costs where panels meet.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import meshio
import numpy as np

from flexmold_jax.design import Target, closest_points, icp_pose
from flexmold_jax.design.metrics import distances
from flexmold_jax.geometry import panels
from flexmold_jax.output import write_json
from flexmold_jax.output.design import target_faces

ROOT = Path(__file__).resolve().parents[1]
H = panels.HALF_WIDTH
NAMES = [f"P{k}" for k in range(1, 10)]


def design_surface(panel, x, z):
    """(k, 3) points of ``panel``'s design surface over panel-frame plan points (x, z), facade coordinates."""
    u, v = (np.asarray(x) + H) / (2 * H), (H - np.asarray(z)) / (2 * H)
    return np.asarray(panel.surface(u, v)).reshape(-1, 3) + np.asarray(panel.offset)


def load_membrane(out: Path, name: str):
    """The verified membrane of ``name`` in facade coordinates: (x (n, 3), F (m, 3))."""
    mesh = meshio.read(out / name / "verification.vtu")
    x, F = np.asarray(mesh.points, float), np.asarray(mesh.cells_dict["triangle"])
    pose = json.loads((out / name / "metrics.json").read_text())["pose"]
    panel = panels.get(name)
    target = Target.from_panel(panel, pose["R"], pose["t_m"], samples=41)
    fit = icp_pose(x, F, target.points, target.R, target.t, target.weights)
    R, t = np.asarray(fit.R), np.asarray(fit.t)
    return (x - t) @ R + np.asarray(panel.offset), F


def _normals(x, F, corr):
    tri = x[F[np.asarray(corr.face)]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _closest(x, F, P):
    corr = closest_points(x, F, P)
    return np.einsum("ij,ijk->ik", np.asarray(corr.bary), x[F[np.asarray(corr.face)]]), _normals(x, F, corr)


def seams(membranes) -> list:
    """Every shared edge of two neighbouring panels: gap and normal jump of the two membranes."""
    rows = []
    for i, a in enumerate(NAMES):
        for b in NAMES[i + 1:]:
            if a not in membranes or b not in membranes:
                continue
            pa, pb = panels.get(a), panels.get(b)
            dx, dz = pb.offset[0] - pa.offset[0], pb.offset[2] - pa.offset[2]
            s = np.linspace(-H, H, 41)
            if abs(abs(dx) - 2 * H) < 1e-9 and abs(dz) < 1e-9:
                x, z = np.full_like(s, np.sign(dx) * H), s  # the edge x = +-H of panel a
            elif abs(abs(dz) - 2 * H) < 1e-9 and abs(dx) < 1e-9:
                x, z = s, np.full_like(s, np.sign(dz) * H)
            else:
                continue
            P = design_surface(pa, x, z)
            qa, na = _closest(*membranes[a], P)
            qb, nb = _closest(*membranes[b], P)
            gap = np.linalg.norm(qa - qb, axis=1) * 1e3
            angle = np.degrees(np.arccos(np.clip(np.abs(np.sum(na * nb, axis=1)), 0.0, 1.0)))
            rows.append(dict(panels=[a, b], gap_mean_mm=float(gap.mean()), gap_max_mm=float(gap.max()),
                             normal_jump_mean_deg=float(angle.mean()), normal_jump_max_deg=float(angle.max())))
    return rows


def cropped(name, x, F):
    """The faces of the membrane over its panel's footprint (all three vertices inside: a gap of up to a
    cell shows between neighbours), and each vertex's distance to the design surface, mm."""
    panel = panels.get(name)
    off = np.asarray(panel.offset)
    inside = np.all(np.abs(x[:, [0, 2]] - off[[0, 2]]) <= H, axis=1)
    Fc = F[np.all(inside[F], axis=1)]
    g = np.linspace(-H, H, 61)
    X, Z = np.meshgrid(g, g, indexing="ij")
    S = design_surface(panel, X.ravel(), Z.ravel())
    return Fc, distances(S, target_faces(S), x) * 1e3


def picture(membranes, path: Path):
    import pyvista as pv

    pv.OFF_SCREEN = True
    plot = pv.Plotter(off_screen=True, shape=(1, 2), window_size=(1800, 800))
    g = np.linspace(-3 * H, 3 * H, 121)
    X, Z = np.meshgrid(g, g, indexing="ij")
    surface = panels.facade_surface()
    u, v = (X.ravel() + 3 * H) / (6 * H), (3 * H - Z.ravel()) / (6 * H)
    P = np.asarray(surface(u, v)).reshape(-1, 3)
    grid = pv.StructuredGrid(*(P[:, i].reshape(X.shape) for i in range(3)))
    grid["height [mm]"] = P[:, 1] * 1e3
    plot.subplot(0, 0)
    plot.add_text("design surface", font_size=12)
    plot.add_mesh(grid, scalars="height [mm]", cmap="viridis", show_edges=False)
    plot.view_vector((0.6, 1.0, 0.8), viewup=(0, 1, 0))
    plot.subplot(0, 1)
    plot.add_text("verified membranes: distance to the design surface [mm]", font_size=12)
    for name, (x, F) in membranes.items():
        Fc, d = cropped(name, x, F)
        mesh = pv.PolyData(x, np.hstack([np.full((len(Fc), 1), 3), Fc]).ravel())
        mesh["distance [mm]"] = d
        plot.add_mesh(mesh, scalars="distance [mm]", cmap="magma", clim=(0.0, 2.0), show_edges=False)
    plot.link_views()
    plot.view_vector((0.6, 1.0, 0.8), viewup=(0, 1, 0))
    plot.screenshot(str(path))
    plot.close()


def markdown(rows) -> str:
    lines = ["| seam | gap mean / max [mm] | normal jump mean / max [deg] |", "|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['panels'][0]}-{r['panels'][1]} | {r['gap_mean_mm']:.3f} / {r['gap_max_mm']:.3f} | "
                     f"{r['normal_jump_mean_deg']:.3f} / {r['normal_jump_max_deg']:.3f} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="the folder of flexmold facade --out")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results" / "facade")
    args = ap.parse_args()
    membranes = {n: load_membrane(args.out, n) for n in NAMES if (args.out / n / "verification.vtu").is_file()}
    missing = [n for n in NAMES if n not in membranes]
    if missing:
        print(f"no verified membrane for {missing}: left out")
    rows = seams(membranes)
    args.results.mkdir(parents=True, exist_ok=True)
    write_json(args.results / "seams.json", dict(seams=rows, panels=sorted(membranes), missing=missing))
    (args.results / "seams.md").write_text(markdown(rows))
    picture(membranes, args.results / "assembled.png")
    print(markdown(rows))
    print(f"wrote {args.results}/seams.json, seams.md, assembled.png")


if __name__ == "__main__":
    main()
