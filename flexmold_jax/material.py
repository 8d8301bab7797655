"""Membrane material: St. Venant-Kirchhoff plane stress (paper Sec. 5.1, 5.3).

The paper's silicone: E = 1.2 MPa, nu = 0.5, h = 3 mm, rho = 1190 kg/m^3.
Lame parameters follow LibShell's examples (plane stress, finite at nu = 0.5):
``alpha = E nu / (1 - nu^2)``, ``beta = E / (2 (1 + nu))``.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

__all__ = ["Material"]


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Material:
    """Homogeneous shell material (a pytree: every field is a differentiable leaf).

    Attributes:
        E: Young's modulus, Pa (> 0).
        nu: Poisson ratio, in (-1, 0.5].
        h: thickness, m (> 0).
        rho: density, kg/m^3 (>= 0).

    Validation runs on concrete values and is skipped for traced ones, so
    ``jax.grad`` with respect to any field goes straight through.
    """

    E: float = 1.2e6
    nu: float = 0.5
    h: float = 3e-3
    rho: float = 1190.0

    def __post_init__(self):
        checks = (("E", lambda v: v > 0, "> 0 Pa"), ("nu", lambda v: -1 < v <= 0.5, "in (-1, 0.5]"),
                  ("h", lambda v: v > 0, "> 0 m"), ("rho", lambda v: v >= 0, ">= 0 kg/m^3"))
        for name, ok, what in checks:
            v = getattr(self, name)
            if _is_concrete(v) and isinstance(v, (int, float, np.ndarray, jax.Array, np.generic)):
                arr = np.asarray(v)
                if arr.shape != () or not np.isfinite(arr) or not ok(float(arr)):
                    raise ValueError(f"Material.{name} must be a finite scalar {what}, found {v!r}")

    @property
    def lame_alpha(self):
        """First plane-stress Lame parameter E nu / (1 - nu^2), Pa."""
        return self.E * self.nu / (1 - self.nu**2)

    @property
    def lame_beta(self):
        """Shear modulus E / (2 (1 + nu)), Pa."""
        return self.E / (2 * (1 + self.nu))
