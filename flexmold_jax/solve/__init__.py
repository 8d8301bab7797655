"""Equilibrium solvers: sparse linear algebra, Newton, implicit differentiation."""
from .equilibrium import EquilibriumContext, solve_equilibrium
from .linear import METHODS, NotPositiveDefinite, solve_general, solve_spd
from .newton import FactorReuse, FreeSystem, NewtonOptions, free_system, newton_solve
from .solution import EquilibriumError, Solution, Status
from .sensitivity import design_dofs, sensitivity_matrix
