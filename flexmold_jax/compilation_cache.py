"""JAX's persistent compilation cache, for the command line and the experiment scripts.

A design compiles some 250-320 XLA programs: energies, gradients and Hessians on the membrane
and on each interior sub-problem, the contact kernels, ICP, the Weingarten solve. On this 2-core
machine that is 48 s of a TP1 design (tracing included). A compiled program depends only on the
function and its argument shapes, so a later run on the same machine mesh can load it from disk.
It loads the same executable, so the results are bit-identical: TP1's design took 161 s with an
empty cache and 146 s with a filled one (10 s of tracing and loading), to the same metrics in
every digit (docs/results.md).

Importing ``flexmold_jax`` does not turn the cache on, because a library should not set up a
process-wide cache. The ``flexmold`` command (``simulate``, ``design``, ``facade``),
``experiments/reproduce_table1.py`` and the test suite turn it on, and keep a cache folder that
JAX already has (``JAX_COMPILATION_CACHE_DIR``); ``flexmold --no-compile-cache ...`` opts out.
Benchmarks run without it, so that their first-call times include compilation.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import jax

__all__ = ["default_cache_dir", "enable_compilation_cache"]


def default_cache_dir() -> Path:
    """``FLEXMOLD_JAX_CACHE`` if set, else ``~/.cache/flexmold_jax/jax``.

    The folder is outside the checkout, so fresh clones on the same machine share it.
    """
    return Path(os.environ.get("FLEXMOLD_JAX_CACHE", Path.home() / ".cache" / "flexmold_jax" / "jax"))


def enable_compilation_cache(directory=None, min_compile_seconds: float = 0.0, *, keep_existing: bool = False) -> Path:
    """Turn on JAX's persistent compilation cache in this process and in the processes it starts.

    Call it before the first jitted call: JAX sets up its cache at the first compilation and
    keeps it. Child processes (dask workers of ``flexmold facade``) inherit the setting through
    the environment variables JAX reads at import.

    Args:
        directory: the cache folder (created if missing); default :func:`default_cache_dir`.
        min_compile_seconds: cache only programs whose compilation took at least this long, s.
            The default, 0, caches every program. The small ones also add up: about 250 per design.
        keep_existing: if JAX already has a cache folder (``JAX_COMPILATION_CACHE_DIR``, or a
            caller that set one up, such as the test suite), leave that setting as it is.

    Returns:
        The cache folder.
    """
    if not (math.isfinite(min_compile_seconds) and min_compile_seconds >= 0):
        raise ValueError(f"min_compile_seconds must be finite and >= 0, found {min_compile_seconds}")
    if keep_existing and jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    folder = Path(directory).expanduser() if directory is not None else default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(float(min_compile_seconds))
    return folder
