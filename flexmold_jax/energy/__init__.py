"""Shell energies (paper Sec. 5.3): StVK stretching, midedge-average bending, pressure, gravity."""
from .api import energy_gradient, energy_hessian, energy_parts, shell_params, topology
from .shell import ShellParams, Terms, Topology, terms_for, total_energy

__all__ = ["energy_gradient", "energy_hessian", "energy_parts", "shell_params", "topology", "ShellParams", "Terms",
           "Topology", "terms_for", "total_energy"]
