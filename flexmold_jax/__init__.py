"""flexmold_jax: differentiable simulation and inverse design of flexible membrane molds.

Importing this package turns on JAX's float64 mode (``jax_enable_x64``): every
solver path works in double precision, since equilibria are resolved to 1e-8 m
on a 0.66 m membrane, where float32 is not enough. This is the package's one
global switch.
"""
import jax as _jax

_jax.config.update("jax_enable_x64", True)
