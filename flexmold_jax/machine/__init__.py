"""The flexible-mold machine (paper Sec. 3-5.3): scene, contact, deflation, p*, interior sub-problem."""
from .contact import Projection, project_to_pipes, segment_distances
from .deflate import DeflationError, DeflationResult, Sensor, deflate, height_at
from .scene import (ContactConfig, MachineScene, MaterialConfig, MembraneConfig, Schedule, Support, default_scene,
                    load_scene, square_supports)
from .interior import InteriorProblem, interior_problem, solve_interior
from .pressure import OptimalPressure, Target, objective_at, optimal_pressure
from .output import principal_membrane_stresses, render_deflation, write_deflation
