"""flexmold_jax: differentiable simulation and inverse design of flexible membrane molds.

A re-implementation of Rist et al., "A Flexible Mold for Facade Panel
Fabrication" (ACM TOG 2024) in JAX.

Importing this package turns on JAX's float64 mode (``jax_enable_x64``): every
solver path works in double precision, since equilibria are resolved to 1e-8 m
on a 0.66 m membrane, where float32 is not enough. It also limits the OpenBLAS
that sparsax bundles (CHOLMOD's BLAS, and only it) to one thread
(``FLEXMOLD_BLAS_THREADS``; :func:`flexmold_jax.solve.linear.set_blas_threads`), the
faster choice on 2 cores. These are the package's two switches on import; JAX's
persistent compilation cache is opt-in (:func:`enable_compilation_cache`, which the
``flexmold`` command turns on).

Units are SI (m, Pa, N, kg), y is up, positions flatten as [x0, y0, z0, x1, ...].

The quickstart (README)::

    import flexmold_jax as fm
    design = fm.design_mold(fm.panels.get("TP1"), fm.default_scene())  # the recommended settings
    fm.write_design(design, "out/tp1")
"""
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import geometry, panels  # noqa: E402
from .compilation_cache import enable_compilation_cache  # noqa: E402
from .config import ConfigError, load_scene  # noqa: E402
from .design import (Ablations, DesignOptions, DesignResult, PressureResult, Target, design_mold,  # noqa: E402
                     initial_supports, optimal_pressure, optimize_supports, weingarten_fit, WeingartenOptions)
from .output import write_design  # noqa: E402
from .energy import energy_gradient, energy_hessian, energy_parts  # noqa: E402
from .geometry import BSplineCurve, BSplineSurface, load_panel  # noqa: E402
from .machine import (ContactConfig, DeflationResult, MachineScene, MaterialConfig, MembraneConfig,  # noqa: E402
                      Schedule, Sensor, Support, deflate, default_scene, square_supports)
from .material import Material  # noqa: E402
from .mesh import Mesh, MeshError, rectangle, rectangle_by_edge  # noqa: E402
from .solve import EquilibriumError, Solution, Status, solve_equilibrium  # noqa: E402

__version__ = "0.1.0"
__all__ = ["geometry", "panels", "enable_compilation_cache", "ConfigError", "load_scene", "Ablations",
           "DesignOptions", "DesignResult", "PressureResult", "Target", "design_mold", "initial_supports",
           "optimal_pressure", "optimize_supports", "weingarten_fit", "WeingartenOptions", "write_design",
           "energy_gradient", "energy_hessian", "energy_parts", "BSplineCurve", "BSplineSurface", "load_panel",
           "ContactConfig", "DeflationResult", "MachineScene", "MaterialConfig", "MembraneConfig", "Schedule",
           "Sensor", "Support", "deflate", "default_scene", "square_supports", "Material", "Mesh", "MeshError",
           "rectangle", "rectangle_by_edge", "EquilibriumError", "Solution", "Status", "solve_equilibrium"]
