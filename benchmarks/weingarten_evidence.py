"""The evidence for the Weingarten model (paper Fig. 6): curvatures against membrane stresses, per face.

    python benchmarks/weingarten_evidence.py [--panels P1 ... P9] [--pressures -600 -1300 -2000]
                                             [--designs benchmarks/results/facade/passes/0]

For each facade panel, its designed boards (``DESIGNS/<panel>/curves.csv``) are deflated on the
default machine at each pressure of the sweep. On every free face over the panel's footprint (the
design pose of ``metrics.json``) it takes the principal curvatures k1 >= k2 (the face's shape
of a B-spline fitted to the membrane there, positive where the membrane bends towards its +y
normal, as under suction) and the principal membrane forces s1 >= s2 (StVK, true forces per deformed length,
N/m), pairs them in that order,
and fits the quadratic law of the Weingarten relation (paper Eq. 5-6), s = lambda |k| + mu, per
pressure. It reports per panel and pressure:

* the fit's lambda (N), mu (N/m) and its rms residual relative to the mean stress;
* the relation lambda (k1|k1| + k2|k2|) + mu (k1 + k2) + p with the fitted law, rms over the
  faces relative to |p| (Eq. 6: zero for a membrane whose stresses follow the law exactly);
* the membrane's own equilibrium s1 k1 + s2 k2 + p, rms relative to |p| (bending and the
  pairing of directions are what it leaves).

The sweep is the machine's working range (-600 to -2000 Pa, paper Sec. 6): the caption of Fig. 6
quotes -0.01 to -0.02 MPa, ten times that, a range the vacuum box does not reach. Writes
``benchmarks/results/weingarten_evidence.json`` and ``.png`` (s against k for P1-P9 at the middle
pressure, with the fitted law).
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from flexmold_jax.design import Target
from flexmold_jax.design.search import pipes
from flexmold_jax.geometry import panels
from flexmold_jax.geometry.fitting import fit_surface
from flexmold_jax.machine import deflate, default_scene
from flexmold_jax.output import write_json
from flexmold_jax.output.deflation import face_membrane_stresses

ROOT = Path(__file__).resolve().parents[1]


def read_curves(path: Path) -> list:
    rows = list(csv.DictReader(path.open()))
    ids = sorted({int(r["curve"]) for r in rows})
    return [np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows if int(r["curve"]) == c])
            for c in ids]


def face_curvatures(x, F, keep) -> np.ndarray:
    """(k, 2) principal curvatures at the centroids of the faces ``keep``, 1/m (largest first): of
    the 8 x 8 degree-4 B-spline fitted to those faces' vertices (normal +y; positive where the
    membrane bends towards it), a smooth surface in place of the mesh's noisy discrete normals."""
    used = np.unique(F[keep])
    fit = fit_surface(x[used])
    index = np.full(len(x), -1)
    index[used] = np.arange(len(used))
    uv = fit.params[index[F[keep]]].mean(axis=1)
    k1, k2, _, _ = fit.surface.principal(uv[:, 0], uv[:, 1])
    return np.stack([np.asarray(k1), np.asarray(k2)], 1)


def panel_faces(panel, pose, x, F, pinned) -> np.ndarray:
    """(m,) bool: faces with no pinned vertex whose centroid lies over the posed panel's footprint."""
    posed = Target.from_panel(panel, np.asarray(pose["R"]), np.asarray(pose["t_m"]), samples=21).posed
    from matplotlib.path import Path as Polygon
    from scipy.spatial import ConvexHull

    hull = ConvexHull(posed[:, [0, 2]])
    inside = Polygon(posed[hull.vertices][:, [0, 2]]).contains_points(x[F].mean(1)[:, [0, 2]])
    return inside & ~np.any(pinned[F], axis=1)


def study(name: str, designs: Path, pressures) -> dict:
    panel = panels.get(name)
    pose = json.loads((designs / name / "metrics.json").read_text())["pose"]
    scene = default_scene(supports=pipes(read_curves(designs / name / "curves.csv"), 0.005))
    rows, inflation = [], None
    for p in pressures:
        res = deflate(scene, p=p, inflation=inflation)
        inflation = res.inflation
        x, F = np.asarray(res.x), scene.mesh.F
        keep = panel_faces(panel, pose, x, F, np.asarray(res.pinned))
        k = face_curvatures(x, F, keep)
        s = face_membrane_stresses(scene.mesh, x, scene.material_model, cauchy=True)[keep]
        A = np.stack([np.abs(k).ravel(), np.ones(k.size)], 1)
        (lam, mu), *_ = np.linalg.lstsq(A, s.ravel(), rcond=None)
        law = lam * np.abs(k) + mu
        relation = lam * (k * np.abs(k)).sum(1) + mu * k.sum(1) + p
        balance = (s * k).sum(1) + p
        rows.append(dict(pressure_pa=p, n_faces=int(keep.sum()), lam_n=float(lam), mu_n_per_m=float(mu),
                         law_rms_relative=float(np.sqrt(np.mean((law - s) ** 2)) / np.mean(s)),
                         relation_rms_relative_to_p=float(np.sqrt(np.mean(relation**2)) / abs(p)),
                         equilibrium_rms_relative_to_p=float(np.sqrt(np.mean(balance**2)) / abs(p)),
                         k=k.tolist() if p == pressures[len(pressures) // 2] else None,
                         s=s.tolist() if p == pressures[len(pressures) // 2] else None))
        print(name, {key: v for key, v in rows[-1].items() if key not in ("k", "s")}, flush=True)
    return dict(panel=name, sweep=rows)


def figure(records, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 3, figsize=(11, 10), sharex=True, sharey=True)
    for ax, rec in zip(axes.ravel(), records):
        mid = next(r for r in rec["sweep"] if r["k"] is not None)
        k, s = np.asarray(mid["k"]), np.asarray(mid["s"])
        ax.scatter(k[:, 0], s[:, 0], s=2, alpha=0.4, label="k1, s1")
        ax.scatter(k[:, 1], s[:, 1], s=2, alpha=0.4, label="k2, s2")
        g = np.linspace(min(k.min(), 0.0), k.max(), 50)
        ax.plot(g, mid["lam_n"] * np.abs(g) + mid["mu_n_per_m"], "k-", lw=1, label="s = lambda |k| + mu")
        ax.set_title(f"{rec['panel']} at {mid['pressure_pa']:.0f} Pa: relation rms "
                     f"{100 * mid['relation_rms_relative_to_p']:.1f} % of p", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("principal curvature k [1/m]")
    for ax in axes[:, 0]:
        ax.set_ylabel("principal membrane force s [N/m]")
    axes[0, 0].legend(fontsize=7, markerscale=4)
    fig.suptitle("python benchmarks/weingarten_evidence.py: per face of the free membrane over each panel")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--panels", nargs="+", default=[f"P{k}" for k in range(1, 10)])
    ap.add_argument("--pressures", nargs="+", type=float, default=[-600.0, -1300.0, -2000.0])
    ap.add_argument("--designs", type=Path, default=ROOT / "benchmarks" / "results" / "facade" / "passes" / "0")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "weingarten_evidence.json")
    args = ap.parse_args()
    records = [study(n, args.designs, args.pressures) for n in args.panels]
    figure(records, args.out.with_suffix(".png"))
    for rec in records:
        for r in rec["sweep"]:
            r.pop("k"), r.pop("s")
    write_json(args.out, dict(pressures_pa=args.pressures, panels=records))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
