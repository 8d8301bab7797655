"""Shared by the benchmark scripts: warm wall-clock timing."""
from __future__ import annotations

import time

import jax
import numpy as np


def timed(fn, repeats: int):
    """Call ``fn()`` ``repeats`` times (compile before); returns (last result, median s, [s per run]).

    JAX outputs are waited for (``block_until_ready``), so each time is the whole computation.
    """
    runs, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t)
    return out, float(np.median(runs)), runs
