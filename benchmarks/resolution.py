"""The simulated machine against its mesh: a convergence study that resolves the strips' phase.

    python benchmarks/resolution.py [--scene default|TP1] [--across 0.002 0.0015 0.001 0.00075 0.0005]
                                    [--phases 4] [--edges 0.01 0.005 0.0025] [--stagger 4] [--out PATH]
                                    [--also band_core=0.015 band_core=0.015,edge=0.005 ...]

Two sequences of deflations of one scene, every setting the library's default but the one refined:

* the strips (``--across``, ``band_edge``; ``band_along`` follows at 5:1), each spacing at
  ``--phases`` phases: the rows shifted across the boards by k / PHASES of the spacing, which puts
  the contact line elsewhere between two rows, as moving a board by that much would;
* the centre of the membrane (``--edges``, ``edge``: the panel region's cells), at the default
  strips and phase 0. The edges are nested (each node of a coarser centre is a node of the finer).

``--scene default``: ``default_scene()`` at -1000 Pa; ``--scene TP1``: a TP1 design's boards at its
p* (-690.5 Pa), the strips placed on those boards: the design kept in
``benchmarks/results/resolution_tp1_design/`` (made on parallel 2 x 10 mm strips), so that the study
does not move when Table 1 is designed again (``--design DIR``: another one).

Two measures of a membrane: its material points (the rest nodes on a lattice over the panel region
that every mesh of the study has, 10 mm for the default edges, compared by their deformed positions) and its surface
(the height of the triangles above a 41 x 41 grid of fixed plan points, as a target's distance to
the membrane sees it, the facets included). The continuum: for the strips, the phase means of the
spacings at or below 1 mm, averaged (they agree to within the phases' scatter: nothing is left to
extrapolate), beside a Richardson fit h0 + C a^q of the phase means over all spacings; for the
centre, Richardson (h0 + C e^q, q from the panel-mean height) over the nested edges. The two add:
continuum = strips' continuum + (centre's continuum - the default centre's run); the finest run,
likewise, with the finest centre's run in place of the centre's continuum. Reported per run:
its distance to the continuum (mean and max), per spacing the phase spread (largest minus smallest
panel-mean height), and for the library's default mesh (phase 0, default spacing and centre) its
distance to the continuum and to the finest run.

Runs are cached in ``benchmarks/results/resolution_runs/`` (gitignored; keyed by everything that
defines them), so an interrupted study resumes. Writes ``benchmarks/results/resolution_<scene>.json``
and ``.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from flexmold_jax.machine import MembraneConfig, deflate, default_scene, height_at
from flexmold_jax.machine.scene import membrane_mesh
from flexmold_jax.output import atomic_path, write_json
from flexmold_jax.solve import clear_factor_cache

ROOT = Path(__file__).resolve().parents[1]
ACROSS = (0.002, 0.0015, 0.001, 0.00075, 0.0005)
EDGES = (0.01, 0.005, 0.0025)
GRID = 41


def base_scene(name: str, design: Path | None = None):
    """(scene, final pressure Pa) of the study's scene: ``default_scene()``, or a Table-1 panel's config with
    the boards and p* of the design in ``design`` (default: ``benchmarks/results/resolution_<panel>_design/``
    where it exists, the stored Table-1 design otherwise)."""
    if name == "default":
        scene = default_scene()
        return scene, scene.pressure
    from deflation import table1_scene  # benchmarks/deflation.py: a design's scene
    frozen = ROOT / "benchmarks" / "results" / f"resolution_{name.lower()}_design"
    return table1_scene(name, design or (frozen if frozen.is_dir() else None))


def shifted_lines(lines, delta: float):
    """Each plan polyline (k, 2) moved by ``delta`` m along its normal, away from the lines' common centre."""
    centre = np.mean(np.concatenate([np.asarray(line) for line in lines]), axis=0)
    out = []
    for line in lines:
        P = np.asarray(line, float)
        t = np.gradient(P, axis=0)
        n = np.stack([-t[:, 1], t[:, 0]], 1) / np.linalg.norm(t, axis=1, keepdims=True)
        n *= np.sign(np.sum((P.mean(0) - centre) * n.mean(0)))
        out.append(tuple(map(tuple, (P + delta * n).tolist())))
    return tuple(out)


def lattice(edges, half: float = 0.1):
    """The material points every mesh of the study shares: rest nodes at multiples of the least common
    multiple of the centre edges (the centre's nodes sit at multiples of its edge), within +-half, m."""
    units = [int(round(x / 0.0005)) for x in edges]
    step = 0.0005 * np.lcm.reduce(units)
    n = int(np.floor(half / step + 1e-9))
    return step * np.arange(-n, n + 1)


def nodes_at(V_rest, x, points):
    """Deformed positions (L, L, 3) m of the rest nodes at (points x points) in plan (an error if one is missing)."""
    key = {(round(a * 1e5), round(b * 1e5)): i for i, (a, b) in enumerate(V_rest[:, [0, 2]])}
    idx = np.array([[key.get((round(a * 1e5), round(b * 1e5)), -1) for b in points] for a in points])
    if np.any(idx < 0):
        raise RuntimeError(f"{np.sum(idx < 0)} material points are not nodes of this mesh")
    return x[idx]


def run(scene, pressure, across: float, phase: float, edge: float, stagger: int, cache: Path, **extra):
    """One deflation (cached by everything that defines it): dict with the membrane ``x`` (n, 3) and its rest
    nodes ``V_rest``, m, the surface heights ``h`` (GRID, GRID) m, time s and counts. The meshes and factors
    are dropped afterwards (a study holds many)."""
    m = scene.membrane
    membrane = dataclasses.replace(m, **{**dict(band_edge=across, band_along=None, edge=edge, band_stagger=stagger,
                                                band_lines=shifted_lines(m.band_lines, phase * across)), **extra})
    sc = dataclasses.replace(scene, membrane=membrane)
    sc = dataclasses.replace(sc, contact=dataclasses.replace(sc.contact, edge_depth=sc.edge_depth))  # resolved, as keyed
    key = hashlib.sha1(repr((sc, pressure)).encode()).hexdigest()[:16]
    path = cache / f"run_a{across:g}_ph{phase:g}_e{edge:g}_s{stagger}{'_x' if extra else ''}_{key}.npz"
    if path.exists():
        z = np.load(path)
        return {k: z[k] for k in z.files}
    t = time.perf_counter()
    res = deflate(sc, p=pressure)
    seconds = time.perf_counter() - t
    hx, hz = sc.panel_half_size
    gx, gz = np.meshgrid(np.linspace(-hx, hx, GRID), np.linspace(-hz, hz, GRID), indexing="ij")
    h = height_at(res.x, sc.mesh.F, np.stack([gx.ravel(), gz.ravel()], 1)).reshape(GRID, GRID)
    out = dict(x=res.x, V_rest=sc.mesh.V_rest, h=h, time=seconds, n_vertices=sc.mesh.n_vertices, steps=len(res.steps),
               contacts=int(res.contact.sum()), penetration_limit=sc.penetration_limit)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    membrane_mesh.cache_clear()
    clear_factor_cache()
    return {k: np.asarray(v) for k, v in out.items()}


def richardson(a, y, w=None):
    """Fit y = h0 + C a^q (weights w); returns (h0, C, q, standard errors of h0 and q)."""
    w = np.ones_like(y) if w is None else w

    def r(p):
        return w * (p[0] + p[1] * a ** p[2] - y)
    p0 = np.array([y[-1], (y[0] - y[-1]) / max(a[0] ** 2 - a[-1] ** 2, 1e-300), 2.0])
    fit = least_squares(r, p0, bounds=([-np.inf, -np.inf, 0.5], [np.inf, np.inf, 6.0]), x_scale="jac")
    s2 = 2 * fit.cost / max(len(a) - 3, 1)
    try:
        se = np.sqrt(np.abs(np.diag(np.linalg.inv(fit.jac.T @ fit.jac) * s2)))
    except np.linalg.LinAlgError:
        se = np.full(3, np.nan)
    return fit.x[0], fit.x[1], fit.x[2], se[0], se[2]


def extrapolate(a, fields, q):
    """Per point: the h0 of h0 + C a^q by least squares over the levels; fields (levels, ...)."""
    A = np.stack([np.ones_like(a), a ** q], 1)
    coef = np.linalg.lstsq(A, fields.reshape(len(a), -1), rcond=None)[0]
    return coef[0].reshape(fields.shape[1:])


def distance(r, nodes_inf, h_inf):
    """(material points: mean, max |x - x_inf|; surface: mean, max |h - h_inf|), mm."""
    dn = np.linalg.norm(r["nodes"] - nodes_inf, axis=-1) * 1e3
    dh = np.abs(r["h"] - h_inf)[np.isfinite(r["h"])] * 1e3
    return float(dn.mean()), float(dn.max()), float(dh.mean()), float(dh.max())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="default", help="'default' or a Table-1 panel (TP1 .. TP4)")
    ap.add_argument("--across", type=float, nargs="*", default=ACROSS, help="strip row spacings, m, coarse to fine")
    ap.add_argument("--phases", type=int, default=4, help="phases of the rows per spacing")
    ap.add_argument("--edges", type=float, nargs="*", default=EDGES, help="nested centre edges, m, coarse to fine")
    ap.add_argument("--stagger", type=lambda v: int(v) if v.isdigit() else v, default=MembraneConfig().band_stagger,
                    help="membrane.band_stagger (1: rows parallel to the boards; 'golden')")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--design", type=Path, default=None, help="a Table-1 panel's design folder (curves.csv, metrics.json)")
    ap.add_argument("--also", nargs="*", default=[], metavar="KEY=VALUE,...",
                    help="further single runs (phase 0) with these MembraneConfig fields changed, e.g. "
                         "band_core=0.015,edge=0.005; each is compared with the default mesh and the finest run")
    args = ap.parse_args()
    also = [{k: float(v) for k, v in (kv.split("=") for kv in spec.split(","))} for spec in args.also]
    default = MembraneConfig()
    suffix = "" if args.stagger == default.band_stagger else f"_stagger{args.stagger}"
    out = args.out or ROOT / "benchmarks" / "results" / f"resolution_{args.scene.lower()}{suffix}.json"
    cache = ROOT / "benchmarks" / "results" / "resolution_runs"
    scene, pressure = base_scene(args.scene, args.design)
    e = np.array(sorted(args.edges, reverse=True))
    centre = {}
    for x in e:
        r = centre[x] = run(scene, pressure, default.band_edge, 0.0, x, args.stagger, cache)
        print(f"centre {x * 1e3:.2f} mm: {int(r['n_vertices'])} vertices, {float(r['time']):.1f} s, "
              f"panel surface mean height {np.nanmean(r['h']) * 1e3:.4f} mm", flush=True)

    a = np.array(sorted(args.across, reverse=True))
    strips = {}
    for x in a:
        for k in range(args.phases):
            r = strips[x, k] = run(scene, pressure, x, k / args.phases, default.edge, args.stagger, cache)
            print(f"strips {x * 1e3:.2f} mm phase {k}/{args.phases}: {int(r['n_vertices'])} vertices, {float(r['time']):.1f} s, "
                  f"{int(r['steps'])} steps, panel surface mean height {np.nanmean(r['h']) * 1e3:.4f} mm", flush=True)
    checks = []
    for spec in also:
        fields = dict(dict(band_edge=default.band_edge, edge=default.edge), **spec)
        r = run(scene, pressure, fields.pop("band_edge"), 0.0, fields.pop("edge"), args.stagger, cache, **fields)
        checks.append((spec, r))
        print(f"also {spec}: {int(r['n_vertices'])} vertices, {float(r['time']):.1f} s, "
              f"panel surface mean height {np.nanmean(r['h']) * 1e3:.4f} mm", flush=True)
    points = lattice(sorted(set(e) | {default.edge}))
    for r in list(strips.values()) + list(centre.values()) + [r for _, r in checks]:
        r["nodes"] = nodes_at(r["V_rest"], r["x"], points)
    # the strips: phase means per spacing; the continuum where they no longer move
    P = args.phases
    mean_y = np.array([[strips[x, k]["nodes"][..., 1].mean() for k in range(P)] for x in a])  # (levels, phases)
    level, spread = mean_y.mean(1), np.ptp(mean_y, axis=1)
    stderr = mean_y.std(1, ddof=1) / np.sqrt(P)
    fine = a <= 0.001 + 1e-12
    nodes_a = np.array([np.mean([strips[x, k]["nodes"] for k in range(P)], axis=0) for x in a])
    h_a = np.array([np.mean([strips[x, k]["h"] for k in range(P)], axis=0) for x in a])
    strip_nodes, strip_h = nodes_a[fine].mean(0), h_a[fine].mean(0)
    strip_h0 = level[fine].mean()
    strip_unc = max(np.ptp(level[fine]) / 2, float(np.max(stderr[fine])))
    h0_fit, C_fit, q_fit, se_h0, se_q = richardson(a, level, 1.0 / np.maximum(stderr, 1e-7))
    # the centre: Richardson over the nested edges
    cy = np.array([centre[x]["nodes"][..., 1].mean() for x in e])
    base = centre[default.edge] if default.edge in centre else strips[default.band_edge, 0]
    if len(e) > 2:
        c_h0, _, c_q, c_se_h0, c_se_q = richardson(e, cy)
        centre_nodes = extrapolate(e, np.array([centre[x]["nodes"] for x in e]), c_q)
        centre_h = extrapolate(e, np.array([centre[x]["h"] for x in e]), c_q)
    else:  # no centre sequence: the continuum of the strips at the default centre
        c_h0, c_q, c_se_h0, c_se_q = cy[-1], np.nan, np.nan, np.nan
        centre_nodes, centre_h = base["nodes"], base["h"]
    nodes_inf = strip_nodes + (centre_nodes - base["nodes"])
    h_inf = strip_h + (centre_h - base["h"])
    finest = centre[e[-1]] if len(e) else base  # the finest run: the strips' continuum at the finest centre
    nodes_fin, h_fin = strip_nodes + (finest["nodes"] - base["nodes"]), strip_h + (finest["h"] - base["h"])

    def row(r, **head):
        """One run's record: ``head`` (what defines it), its counts, its panel-mean height and distances."""
        dn, dN, dh, dH = distance(r, nodes_inf, h_inf)
        fn, _, fh, _ = distance(r, nodes_fin, h_fin)
        return dict(**head, n_vertices=int(r["n_vertices"]), time_s=float(r["time"]), steps=int(r["steps"]),
                    contacts=int(r["contacts"]), penetration_limit_m=float(r["penetration_limit"]),
                    panel_mean_height_mm=float(r["nodes"][..., 1].mean() * 1e3), to_continuum_nodes_mean_mm=dn,
                    to_continuum_nodes_max_mm=dN, to_continuum_surface_mean_mm=dh, to_continuum_surface_max_mm=dH,
                    to_finest_nodes_mean_mm=fn, to_finest_surface_mean_mm=fh)

    rows = [row(strips[x, k], sequence="strips", across_m=float(x), edge_m=default.edge, phase=k / P)
            for x in a for k in range(P)]
    rows += [row(centre[x], sequence="centre", across_m=default.band_edge, edge_m=float(x), phase=0.0) for x in e]
    for spec, r in checks:
        dd = distance(base, r["nodes"], r["h"])
        rows.append(dict(row(r, sequence="also", changed=spec, phase=0.0), to_default_nodes_mean_mm=dd[0],
                         to_default_surface_mean_mm=dd[2]))
    levels = [dict(across_m=float(x), n_vertices=int(strips[x, 0]["n_vertices"]),
                   mean_time_s=float(np.mean([strips[x, k]["time"] for k in range(P)])),
                   phase_mean_height_mm=float(level[i] * 1e3), phase_spread_mm=float(spread[i] * 1e3),
                   phase_mean_to_strip_continuum_mm=float(np.linalg.norm(nodes_a[i] - strip_nodes, axis=-1).mean() * 1e3))
              for i, x in enumerate(a)]
    d_default = distance(base, nodes_inf, h_inf)
    d_finest = distance(base, nodes_fin, h_fin)
    summary = dict(scene=args.scene, pressure_pa=float(pressure), phases=P, stagger=args.stagger,
                   material_points=dict(spacing_m=float(points[1] - points[0]), count=int(points.size ** 2)),
                   default=dict(band_edge_m=default.band_edge, edge_m=default.edge),
                   strips=dict(continuum_panel_mean_height_mm=float(strip_h0 * 1e3), uncertainty_mm=float(strip_unc * 1e3),
                               from_spacings_m=[float(x) for x in a[fine]],
                               richardson=dict(h0_mm=float(h0_fit * 1e3), h0_se_mm=float(se_h0 * 1e3), order=float(q_fit),
                                               order_se=float(se_q))),
                   centre=dict(continuum_panel_mean_height_mm=float(c_h0 * 1e3), h0_se_mm=float(c_se_h0 * 1e3),
                               order=float(c_q), order_se=float(c_se_q)),
                   continuum_panel_mean_height_mm=float(nodes_inf[..., 1].mean() * 1e3),
                   default_mesh_to_continuum=dict(nodes_mean_mm=d_default[0], nodes_max_mm=d_default[1],
                                                  surface_mean_mm=d_default[2], surface_max_mm=d_default[3]),
                   finest=dict(edge_m=float(e[-1]) if len(e) else default.edge,
                               panel_mean_height_mm=float(nodes_fin[..., 1].mean() * 1e3)),
                   default_mesh_to_finest=dict(nodes_mean_mm=d_finest[0], nodes_max_mm=d_finest[1],
                                               surface_mean_mm=d_finest[2], surface_max_mm=d_finest[3]))
    write_json(out, dict(summary=summary, levels=levels, runs=rows))
    for lv in levels:
        print(f"strips {lv['across_m'] * 1e3:5.2f} mm: {lv['n_vertices']:6d} vertices, {lv['mean_time_s']:6.1f} s, phase mean "
              f"{lv['phase_mean_height_mm']:.4f} mm, spread {lv['phase_spread_mm']:.4f} mm")
    print(f"strips' continuum {strip_h0 * 1e3:.4f} +- {strip_unc * 1e3:.4f} mm (Richardson over all: {h0_fit * 1e3:.4f} +- "
          f"{se_h0 * 1e3:.4f} mm, order {q_fit:.2f} +- {se_q:.2f}); centre: {c_h0 * 1e3:.4f} +- {c_se_h0 * 1e3:.4f} mm, "
          f"order {c_q:.2f} +- {c_se_q:.2f}")
    print(f"the default mesh to the continuum: material points {d_default[0]:.4f} / {d_default[1]:.4f} mm, "
          f"surface {d_default[2]:.4f} / {d_default[3]:.4f} mm (mean / max)")
    print(f"the default mesh to the finest run: material points {d_finest[0]:.4f} / {d_finest[1]:.4f} mm, "
          f"surface {d_finest[2]:.4f} / {d_finest[3]:.4f} mm (mean / max)")
    for row in (x for x in rows if x["sequence"] == "also"):
        print(f"also {row['changed']}: panel mean height {row['panel_mean_height_mm']:.4f} mm; the default mesh to it: "
              f"material points {row['to_default_nodes_mean_mm']:.4f} mm, surface {row['to_default_surface_mean_mm']:.4f} mm (mean)")
    plot(out.with_suffix(".png"), rows, levels, summary)
    print(f"wrote {out}")


def plot(path: Path, rows, levels, summary):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    st = [r for r in rows if r["sequence"] == "strips"]
    ax.plot([r["across_m"] * 1e3 for r in st], [r["panel_mean_height_mm"] for r in st], "o", ms=4, mfc="none",
            label="each phase of the rows")
    ax.plot([lv["across_m"] * 1e3 for lv in levels], [lv["phase_mean_height_mm"] for lv in levels], "s-", label="phase mean")
    h0, u = summary["strips"]["continuum_panel_mean_height_mm"], summary["strips"]["uncertainty_mm"]
    ax.axhspan(h0 - u, h0 + u, color="gray", alpha=0.3, label="the strips' continuum")
    ax.set_xlabel("strip row spacing across the boards [mm]")
    ax.set_ylabel("panel-region mean height [mm]")
    ax.set_title(f"{summary['scene']} scene, stagger {summary['stagger']}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    for seq, mark in (("strips", "o"), ("centre", "D")):
        r = [r for r in rows if r["sequence"] == seq]
        for key, what, fill in (("to_finest_surface_mean_mm", "surface", "none"), ("to_finest_nodes_mean_mm", "material points", None)):
            bx.loglog([x["time_s"] for x in r], [max(x[key], 1e-4) for x in r], mark, mfc=fill, ms=5,
                      label=f"{seq} refined: {what}")
        for x in r:
            if x["phase"] == 0:
                lab = f"{x['across_m'] * 1e3:g} mm rows" if seq == "strips" else f"{x['edge_m'] * 1e3:g} mm centre"
                bx.annotate(lab, (x["time_s"], max(x["to_finest_surface_mean_mm"], 1e-4)), fontsize=7)
    bx.axhline(0.05, color="gray", lw=0.8, ls=":")
    bx.axhline(0.02, color="gray", lw=0.8, ls="--")
    bx.set_xlabel("time per deflation [s]")
    bx.set_ylabel("mean distance to the finest run [mm]")
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")


if __name__ == "__main__":
    main()
