"""The machine against its mesh: where the strips' rows sit relative to the boards must not move the panel."""
import dataclasses

import numpy as np

from flexmold_jax.machine import MembraneConfig, deflate, default_scene, height_at


def _panel_height(stagger: int, phase: float, across: float = 0.002) -> float:
    """Mean height (mm) of the default scene's panel region on a coarse mesh with ``across`` strips, the rows
    shifted outward across every board by ``phase`` of their spacing (as if each board had moved that much)."""
    m = MembraneConfig(edge=0.02, coarse_edge=0.04, fine_half_size=0.16, band_edge=across, band_half_width=0.01,
                       band_stagger=stagger)
    scene = default_scene(membrane=m)
    lines = []
    for line in scene.membrane.band_lines:  # the four boards run along x or z at x, z = +-0.13
        P = np.array(line)
        k = 0 if np.ptp(P[:, 0]) < np.ptp(P[:, 1]) else 1
        P[:, k] += phase * across * np.sign(P[0, k])
        lines.append(tuple(map(tuple, P.tolist())))
    scene = dataclasses.replace(scene, membrane=dataclasses.replace(scene.membrane, band_lines=tuple(lines)))
    res = deflate(scene)
    grid = np.stack([a.ravel() for a in np.meshgrid(np.linspace(-0.1, 0.1, 21), np.linspace(-0.1, 0.1, 21))], 1)
    return float(np.nanmean(height_at(res.x, scene.mesh.F, grid)) * 1e3)


def test_staggered_rows_make_the_panel_independent_of_where_the_rows_sit():
    """Rows parallel to the boards: half a row's shift moves the panel by about 0.1 mm (the contact line meets
    the rows elsewhere, and the bending layer where the membrane leaves the board is resolved differently).
    Staggered rows take every position along each board, and the same shift moves the panel 7 times less."""
    parallel = abs(_panel_height(1, 0.0) - _panel_height(1, 0.5))
    staggered = abs(_panel_height(4, 0.0) - _panel_height(4, 0.5))
    assert parallel > 0.05, parallel
    assert staggered < 0.3 * parallel and staggered < 0.025, (staggered, parallel)
