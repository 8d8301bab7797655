"""flexmold_jax: differentiable simulation and inverse design of flexible membrane molds.

A re-implementation of Rist et al., "A Flexible Mold for Facade Panel
Fabrication" (ACM TOG 2024) in JAX.

Importing this package turns on JAX's float64 mode (``jax_enable_x64``): every
solver path works in double precision, since equilibria are resolved to 1e-8 m
on a 0.66 m membrane, where float32 is not enough. This is the package's one
global switch on import; JAX's persistent compilation cache is opt-in
(:func:`enable_compilation_cache`, which the ``flexmold`` command turns on).

Units are SI (m, Pa, N, kg), y is up, positions flatten as [x0, y0, z0, x1, ...].
"""
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import geometry, panels  # noqa: E402
from .compilation_cache import enable_compilation_cache  # noqa: E402
from .design import DesignOptions, MoldDesign, design_mold, initial_supports, weingarten_fit  # noqa: E402
from .energy import energy_gradient, energy_hessian, energy_parts  # noqa: E402
from .geometry import BSplineCurve, BSplineSurface, load_panel  # noqa: E402
from .machine import MachineScene, Sensor, Target, deflate, load_scene, optimal_pressure  # noqa: E402
from .material import Material  # noqa: E402
from .mesh import Mesh, MeshError, rectangle, rectangle_by_edge  # noqa: E402
from .solve import EquilibriumError, Solution, Status, solve_equilibrium  # noqa: E402

__version__ = "0.1.0"
__all__ = ["geometry", "panels", "DesignOptions", "MoldDesign", "design_mold", "initial_supports", "weingarten_fit", "BSplineCurve", "BSplineSurface", "load_panel", "MachineScene", "Sensor",
           "Target", "deflate", "load_scene", "optimal_pressure", "Material", "Mesh", "MeshError", "rectangle", "rectangle_by_edge", "energy_parts",
           "energy_gradient", "energy_hessian", "solve_equilibrium", "Solution", "Status",
           "EquilibriumError", "enable_compilation_cache"]
