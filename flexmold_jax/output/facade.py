"""A facade run's report: ``facade.md``, the console verdict, and the assembled picture.

:func:`facade_markdown` tables a :func:`flexmold_jax.facade.run_facade` record: the check before
the designs, each panel alone and after the seam passes, and every seam (gap and kink, mean and
max) after each pass. :func:`facade_verdict` is its one-line summary (the worst seam).
:func:`assembled_picture` renders the facade as it would be assembled: each verified membrane
placed by its re-fitted pose, cut exactly along its panel's footprint, coloured by its distance to
the design surface, with the seams drawn coloured by their gap.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..design.metrics import distances
from ..design.seams import footprint, to_facade
from ..geometry import panels
from .design import target_faces
from .files import atomic_path, vtk_faces

__all__ = ["facade_markdown", "facade_verdict", "seams_markdown", "assembled_picture"]


def _fmt(v, spec=".3f"):
    return "-" if v is None else format(v, spec)


def _worst(seams: list[dict]) -> dict | None:
    return max(seams, key=lambda s: (s["kink_max_deg"], s["gap_max_mm"]), default=None)


def facade_verdict(record: dict) -> str:
    """One line: the facade's worst seam (largest kink) after its last pass, beside the panels alone."""
    passes = record.get("passes") or []
    last = _worst(record.get("seams") or [])
    if last is None:
        return "facade: no seam measured (no two neighbouring panels verified)"
    line = (f"worst seam {'-'.join(last['panels'])}: gap {last['gap_mean_mm']:.2f} mean / {last['gap_max_mm']:.2f} "
            f"max mm, kink {last['kink_mean_deg']:.2f} / {last['kink_max_deg']:.2f} deg")
    if len(passes) > 1:
        alone = _worst(passes[0]["seams"])
        if alone is not None:
            line += (f" after {len(passes) - 1} seam pass(es); alone {'-'.join(alone['panels'])}: gap "
                     f"{alone['gap_mean_mm']:.2f} / {alone['gap_max_mm']:.2f} mm, kink {alone['kink_mean_deg']:.2f} / "
                     f"{alone['kink_max_deg']:.2f} deg")
    return line


def seams_markdown(passes: list[dict]) -> list[str]:
    """Table lines: per seam, gap and kink (mean / max) after each pass."""
    if not passes or not passes[0]["seams"]:
        return []
    names = [f"pass {p['index']}" + (" (alone)" if p["index"] == 0 else "") for p in passes]
    head = "| seam | " + " | ".join(f"gap {n} [mm] | kink {n} [deg]" for n in names) + " |"
    lines = [head, "|---|" + "---|---|" * len(passes)]
    by_pass = [{"-".join(s["panels"]): s for s in p["seams"]} for p in passes]
    for key in by_pass[0]:
        cells = []
        for b in by_pass:
            s = b.get(key)
            cells += (["-", "-"] if s is None else [f"{s['gap_mean_mm']:.3f} / {s['gap_max_mm']:.3f}",
                                                    f"{s['kink_mean_deg']:.2f} / {s['kink_max_deg']:.2f}"])
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return lines


def _checks_markdown(checks: list[dict]) -> list[str]:
    if not checks:
        return []
    lines = ["Check before the designs (Weingarten fit: the start's predicted error):", "",
             "| panel | fit rms / max [mm] | predicted | what would help |", "|---|---|---|---|"]
    for c in checks:
        help_ = "-"
        if c.get("alternatives"):
            best = c["alternatives"][0]
            help_ = (f"{best['split']}: fit {' and '.join(f'{v:.3f}' for v in best['weingarten_rms_mm'])} mm rms"
                     + (f" ({'; '.join(best['problems'])})" if best["problems"] else ""))
        lines.append(f"| {c['panel']} | {c['weingarten_rms_mm']:.3f} / {c['weingarten_max_mm']:.3f} | "
                     f"{'large error' if c['predicted_large'] else 'fits'}"
                     f"{' (' + '; '.join(c['problems']) + ')' if c['problems'] else ''} | {help_} |")
    return lines + [""]


def facade_markdown(record: dict) -> str:
    """Markdown report of a facade run (module docstring)."""
    passes = record.get("passes") or []
    alone = {r["panel"]: r for r in passes[0]["panels"]} if len(passes) > 1 else {}
    timing = (f"workers: {record['workers']} ({record['scheduler']}), wall {record['wall_s']:.1f} s "
              f"(+ {record.get('startup_s', 0.0):.1f} s cluster start, {record.get('check_s', 0.0):.1f} s check), "
              f"sum of panel times {record['sum_task_s']:.1f} s")
    if record.get("parallel_efficiency"):
        timing += (f", parallel efficiency {record['parallel_efficiency']:.2f} (sum / (wall x workers); the speed-up "
                   f"is wall(1 worker) / wall(N): experiments/facade_speedup.py)")
    lines = [f"# Facade: {len(record['panels'])} panels", "", timing]
    if len(passes) > 1:
        lines.append("; per pass (wall / sum of panel times): " + ", ".join(
            f"{p['index']}: {p['wall_s']:.0f} / {p['sum_task_s']:.0f} s" for p in passes))
    lines += ["", *_checks_markdown(record.get("checks") or [])]
    lines += ["| panel | MAE start [mm] | MAX start [mm] | MAE opt [mm] | MAX opt [mm] | MAE verif [mm] "
              "| MAX verif [mm] | alone: MAE / MAX verif [mm] | p* [Pa] | h0 [mm] | rounds | steps | time [s] |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in record["panels"]:
        a = alone.get(r["panel"]) or {}
        a_cell = f"{_fmt(a.get('mae_mm'))} / {_fmt(a.get('max_mm'))}" if a else "-"
        if r.get("error"):
            lines.append(f"| {r['panel']} | failed: {r['error'][:120].replace('|', '/')} | | | | | | {a_cell} "
                         f"| | | | | {_fmt(r.get('seconds'), '.1f')} |")
            continue
        m = r.get("metrics") or {}
        i, o, v = m.get("initial") or {}, m.get("optimized") or {}, m.get("verification") or {}
        h0 = r.get("h0_m")
        lines.append(f"| {r['panel']} | {_fmt(i.get('mae_mm'))} | {_fmt(i.get('max_mm'))} | {_fmt(o.get('mae_mm'))} | "
                     f"{_fmt(o.get('max_mm'))} | {_fmt(v.get('mae_mm'))} | {_fmt(v.get('max_mm'))} | {a_cell} | "
                     f"{_fmt(r.get('p_star_pa'), '.1f')} | {_fmt(None if h0 is None else 1e3 * h0, '.1f')} | "
                     f"{r.get('rounds', '-')} | {r.get('steps', '-')} | "
                     f"{_fmt(r.get('seconds'), '.1f')}{' (reused)' if r.get('reused') else ''} |")
    seam_lines = seams_markdown(passes)
    if seam_lines:
        lines += ["", "Seams: gap between the two verified membranes (mean / max) and the kink, the angle between "
                  "their normals, along each shared edge:", "", *seam_lines, "", facade_verdict(record)]
    return "\n".join(lines) + "\n"


def _design_surface(panel, n: int = 61):
    """(n * n, 3) the panel's design surface on a parameter grid, facade coordinates, and its faces."""
    u = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(u, u, indexing="ij")
    S = np.asarray(panel.surface(U.ravel(), V.ravel())).reshape(-1, 3) + np.asarray(panel.offset)
    return S, target_faces(S)


def assembled_picture(placed: dict, seams, seam_rows: list[dict], path, window=(1800, 800)) -> str | None:
    """Render the assembled facade (module docstring) to ``path`` (PNG); returns its path, or None when
    no membrane could be read.

    ``placed``: {panel name: (verification VTU path, {"R", "t"} its re-fitted pose)}; ``seams``: the
    :class:`~flexmold_jax.design.Seam` s; ``seam_rows``: their :func:`~flexmold_jax.design.seam_metrics`.
    """
    import meshio
    import pyvista as pv

    pv.OFF_SCREEN = True
    surfaces = {name: _design_surface(panels.get(name)) for name in placed}
    parts = []
    for name, (vtu, pose) in placed.items():
        if pose is None or not Path(vtu).is_file():
            continue
        mesh = meshio.read(vtu)
        panel = panels.get(name)
        x = to_facade(mesh.points, np.asarray(pose["R"]), np.asarray(pose["t"]), panel.offset)
        F = np.asarray(mesh.cells_dict["triangle"])
        x0, x1, z0, z1 = footprint(panel)
        poly = pv.PolyData(x, vtk_faces(F))
        cut = poly.clip_box((x0, x1, -10.0, 10.0, z0, z1), invert=False).extract_surface(algorithm="dataset_surface")
        S, SF = surfaces[name]
        cut["distance [mm]"] = 1e3 * distances(S, SF, np.asarray(cut.points, float))
        parts.append(cut)
    if not parts:
        return None
    plot = pv.Plotter(off_screen=True, shape=(1, 2), window_size=window)
    plot.subplot(0, 0)
    plot.add_text("design surface", font_size=12)
    for S, SF in surfaces.values():
        grid = pv.PolyData(S, vtk_faces(SF))
        grid["height [mm]"] = S[:, 1] * 1e3
        plot.add_mesh(grid, scalars="height [mm]", cmap="viridis", show_edges=False)
    plot.view_vector((0.6, 1.0, 0.8), viewup=(0, 1, 0))
    plot.subplot(0, 1)
    plot.add_text("verified membranes, cut at their footprints: distance to the design surface [mm];\n"
                  "seams: gap between neighbours [mm]", font_size=11)
    for cut in parts:
        plot.add_mesh(cut, scalars="distance [mm]", cmap="magma", clim=(0.0, 2.0), show_edges=False)
    rows = {"-".join(r["panels"]): r for r in seam_rows}
    gmax = max([max(r["gap_mm"]) for r in seam_rows] + [0.5])
    for s in seams:
        r = rows.get(s.key)
        if r is None:
            continue
        line = pv.lines_from_points(s.edge + np.array([0.0, 0.002, 0.0]))
        line["seam gap [mm]"] = np.asarray(r["gap_mm"])
        plot.add_mesh(line.tube(radius=0.002), scalars="seam gap [mm]", cmap="coolwarm", clim=(0.0, gmax))
    plot.link_views()
    plot.view_vector((0.6, 1.0, 0.8), viewup=(0, 1, 0))
    with atomic_path(path) as tmp:
        plot.screenshot(str(tmp))
    plot.close()
    return str(path)
