"""Panel library (test panels TP1..TP4, facade P1..P9) and panel loading.

Thin re-export of `flexmold_jax.geometry.panels` and `flexmold_jax.geometry.io.load_panel`.
"""
from .geometry.io import load_panel
from .geometry.panels import PAPER_K_RANGES, PAPER_P8_GAUSS_AREA, Panel, facade_surface, get, measure, names, summary

__all__ = ["Panel", "PAPER_K_RANGES", "PAPER_P8_GAUSS_AREA", "names", "get", "summary", "measure", "facade_surface", "load_panel"]
