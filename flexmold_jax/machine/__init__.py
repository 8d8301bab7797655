"""The flexible-mold machine (paper Sec. 3-5.3): scene, contact, deflation, interior sub-problem.

It knows nothing of target panels: the distance to a target and p* live in
:mod:`flexmold_jax.design`.
"""
from .contact import Projection, project_to_pipes, segment_distances
from .deflate import DeflationError, DeflationResult, Sensor, deflate, height_at
from .interior import InteriorProblem, interior_problem, solve_interior
from .scene import (ContactConfig, MachineScene, MaterialConfig, MembraneConfig, Schedule, Support, default_scene,
                    square_supports)

__all__ = ["Projection", "project_to_pipes", "segment_distances", "DeflationError", "DeflationResult", "Sensor",
           "deflate", "height_at", "InteriorProblem", "interior_problem", "solve_interior", "ContactConfig",
           "MachineScene", "MaterialConfig", "MembraneConfig", "Schedule", "Support", "default_scene",
           "square_supports"]
