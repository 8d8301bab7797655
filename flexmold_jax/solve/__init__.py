"""Equilibrium solvers: sparse linear algebra, Newton, implicit differentiation."""
from .linear import METHODS, NotPositiveDefinite, solve_general, solve_spd
from .newton import FreeSystem, NewtonOptions, free_system, solve_equilibrium
from .solution import EquilibriumError, Solution, Status
