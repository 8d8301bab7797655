"""Shared test fixtures: float64, a persistent compilation cache, the reference data."""
import os
from pathlib import Path

import numpy as np
import pytest

import flexmold_jax  # turns on x64

ROOT = Path(__file__).resolve().parents[1]


def coarse_facade(rounds: int, max_steps: int, seams: str) -> str:
    """A facade config of P5 above P8 (they share an edge) on a coarse membrane, designs of ``rounds``
    rounds of at most ``max_steps`` steps from Eq. 7's height, ``seams`` the [seams] table's lines, no
    figures: a facade of real designs in minutes."""
    return ('panels = ["P5", "P8"]\n[machine.membrane]\nedge = 0.02\ncoarse_edge = 0.03\nfine_half_size = 0.16\n'
            f'band_edge = 0\n[design]\nrounds = {rounds}\nmax_steps = {max_steps}\nh0 = "eq7"\n[seams]\n{seams}\n'
            '[out]\nfigures = false\n')


# a persistent compilation cache outside the checkout, so fresh clones on the same machine reuse it
flexmold_jax.enable_compilation_cache(min_compile_seconds=0.5)


def reference_dir() -> Path:
    """FLEXMOLD_REFERENCE_DIR, default ../shared/reference/libshell from the repository root."""
    return Path(os.environ.get("FLEXMOLD_REFERENCE_DIR", ROOT.parent / "shared" / "reference" / "libshell"))


def reference_files():
    d = reference_dir()
    return sorted(d.glob("*.npz")) if d.is_dir() else []


def load_reference(path):
    """Open a reference .npz, failing with a clear message when the data is missing."""
    if path is None:
        d = reference_dir()
        why = "does not exist" if not d.is_dir() else "holds no .npz files"
        pytest.fail(f"LibShell reference data not found: {d} {why}. Set FLEXMOLD_REFERENCE_DIR to a folder "
                    "of reference .npz files (see ../shared/reference/libshell/README.md).")
    return dict(np.load(path, allow_pickle=False))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
