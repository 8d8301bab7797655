"""Result files above the library: JSON, membranes (VTU/PLY), a design's machine outputs and figures.

Everything here is written atomically (a temporary file in the target folder, then
``os.replace``), so an interrupted run never leaves a partial file under a result's
name. :func:`write_design` writes a design's folder (metrics.json, curves CSV/DXF,
membrane and target VTU/PLY, machine.json, figures, and ``design.3dm`` when rhino3dm is
installed); :func:`write_deflation` a deflated machine state; :func:`write_compas` a design's
results as COMPAS data (needs compas).
"""
from .compas_data import design_to_compas, write_compas
from .deflation import principal_membrane_stresses, render_deflation, write_deflation
from .design import board_frames, shown_membrane, target_faces, write_design
from .files import atomic_path, write_json, write_membrane, write_text
from .rhino import write_3dm
from .tables import checks_table, metric_line, panels_table

__all__ = ["atomic_path", "write_json", "write_membrane", "write_deflation", "render_deflation",
           "principal_membrane_stresses", "write_design", "board_frames", "target_faces", "shown_membrane",
           "write_3dm", "design_to_compas", "write_compas", "write_text", "panels_table", "checks_table",
           "metric_line"]
