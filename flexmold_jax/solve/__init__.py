"""Equilibrium solvers: sparse linear algebra, Newton, implicit differentiation."""
from .equilibrium import EquilibriumContext, solve_equilibrium
from .linear import METHODS, NotPositiveDefinite, clear_factor_cache, solve_general, solve_spd
from .newton import FactorReuse, FreeSystem, NewtonOptions, free_system, newton_solve
from .sensitivity import design_dofs, sensitivity_matrix
from .solution import EquilibriumError, Solution, Status

__all__ = ["EquilibriumContext", "solve_equilibrium", "METHODS", "NotPositiveDefinite", "clear_factor_cache",
           "solve_general", "solve_spd",
           "FactorReuse", "FreeSystem", "NewtonOptions", "free_system", "newton_solve", "design_dofs",
           "sensitivity_matrix", "EquilibriumError", "Solution", "Status"]
