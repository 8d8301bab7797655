"""Geometry: B-spline curves and surfaces, curvature, fitting, polylines, panel library, mesh I/O.

Conventions (see docs/geometry.md): metres, y up, float64; parameter domain
[0, 1] / [0, 1]^2; unit normal = normalised S_u x S_v (panels: +y); curvature
is positive where the surface bends towards the normal (deflated bowl: H > 0).
"""
from . import curvature, panels
from .bspline import BSplineCurve, BSplineSurface, basis_functions, basis_matrices, clamped_knots, span_quadrature
from .fitting import (
    CurveFit,
    SurfaceFit,
    closest_points,
    extend_surface,
    fit_curve,
    fit_surface,
    lsq_surface,
    plane_parameters,
    thin_plate_gram,
    triangulate,
)
from .io import compas_panel, load_panel, read_curve, read_mesh, read_surface, write_curve, write_mesh, write_surface
from .panels import Panel
from .polyline import PolylinePoint, closest_on_polyline, closest_on_segments, segment_feet

__all__ = [
    "BSplineCurve",
    "BSplineSurface",
    "basis_functions",
    "basis_matrices",
    "clamped_knots",
    "span_quadrature",
    "curvature",
    "panels",
    "Panel",
    "CurveFit",
    "SurfaceFit",
    "closest_points",
    "extend_surface",
    "fit_curve",
    "fit_surface",
    "lsq_surface",
    "plane_parameters",
    "thin_plate_gram",
    "triangulate",
    "PolylinePoint",
    "closest_on_polyline",
    "closest_on_segments",
    "segment_feet",
    "load_panel",
    "compas_panel",
    "read_curve",
    "read_mesh",
    "read_surface",
    "write_curve",
    "write_mesh",
    "write_surface",
]
