"""The command line's tables and report lines: the panel library, panel checks, a design's metrics.

Markdown tables (printed, and written as ``panels.md`` / ``checks.md``) of the rows that
``flexmold panels`` and ``flexmold panels --check`` build, and the one-line metrics summary that
``flexmold design`` prints.
"""
from __future__ import annotations

from ..geometry import panels

__all__ = ["panels_table", "checks_table", "metric_line"]


def panels_table(rows) -> str:
    """Markdown table of :func:`~flexmold_jax.geometry.panels.summary` rows with their ``paper_K_range``."""
    lines = ["| panel | K min [1/m^2] | K max [1/m^2] | int abs(K) dA [sr] | H min [1/m] | H max [1/m] | paper K range |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["paper_K_range"]
        scope = "" if r["name"] in panels.PAPER_K_RANGES else "facade "
        lines.append(f"| {r['name']} | {r['K_min']:.3f} | {r['K_max']:.3f} | {r['gauss_image_area']:.4f} | "
                     f"{r['H_min']:.3f} | {r['H_max']:.3f} | {scope}[{lo}, {hi}] |")
    return "\n".join(lines) + "\n"


def checks_table(rows) -> str:
    """Markdown table of :meth:`~flexmold_jax.design.screen.PanelCheck.as_dict` rows, with the verdict."""
    lines = ["| panel | K min / max [1/m^2] | H min / max [1/m] | Weingarten fit rms / max [mm] | h0 (Eq. 7) [mm] | "
             "supports reach x / z [mm] | fits |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "yes" if r["fits"] else "no: " + "; ".join(r["problems"])
        lines.append(f"| {r['name']} | {r['K_min']:.2f} / {r['K_max']:.2f} | {r['H_min']:.2f} / {r['H_max']:.2f} | "
                     f"{r['weingarten_rms_mm']:.3f} / {r['weingarten_max_mm']:.3f} | {r['h0_mm']:.0f} "
                     f"({r['h0_eq7_mm']:.0f}) | {r['supports_extent_mm'][0]:.0f} / {r['supports_extent_mm'][1]:.0f} | "
                     f"{verdict} |")
    return "\n".join(lines) + "\n"


def metric_line(summary: dict) -> str:
    """``initial MAE a / MAX b mm; optimised ...; verification ...`` of a design summary's ``metrics``."""
    m = summary.get("metrics") or {}
    parts = []
    for key, label in (("initial", "initial"), ("optimized", "optimised"), ("verification", "verification")):
        v = m.get(key)
        if v:
            parts.append(f"{label} MAE {v['mae_mm']:.3f} / MAX {v['max_mm']:.3f} mm")
    return "; ".join(parts)
