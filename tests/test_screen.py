"""The quick check of a panel before a design (flexmold_jax.design.screen) against shapes with known answers.

A spherical cap is a Weingarten surface (constant H and K), so the fit must find it almost
exactly and its curvatures are 1/r^2 and 1/r; the same cap grown three times over cannot be made on
the 660 x 880 mm membrane, and the check must say so before any simulation.
"""
import json

import numpy as np
import pytest

from flexmold_jax.design.screen import check_panel
from flexmold_jax.geometry.fitting import fit_surface
from flexmold_jax.geometry.panels import Panel
from flexmold_jax.machine import default_scene

RADIUS = 0.5  # m


def sphere_cap(half: float, dome: bool = False) -> Panel:
    """A bowl, the cap of a sphere of RADIUS over the square |x|, |z| <= half (the sag of a membrane
    under suction: H > 0 with the normal up), or the dome (``dome``)."""
    u = np.linspace(-half, half, 25)
    X, Z = np.meshgrid(u, u, indexing="ij")
    Y = (-1 if dome else 1) * (RADIUS - np.sqrt(RADIUS**2 - X**2 - Z**2))
    return Panel(f"cap{half}", fit_surface(np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)).surface, "sphere cap")


def test_a_sphere_cap_is_a_weingarten_surface_with_known_curvature():
    c = check_panel(sphere_cap(0.1), default_scene())
    assert c.K_min == pytest.approx(1 / RADIUS**2, rel=0.02) and c.K_max == pytest.approx(1 / RADIUS**2, rel=0.02)
    assert abs(c.H_min) == pytest.approx(1 / RADIUS, rel=0.02) and abs(c.H_max) == pytest.approx(1 / RADIUS, rel=0.02)
    assert not c.mixed_sign
    assert c.weingarten_rms_mm < 0.01 and c.weingarten_max_mm < 0.05
    assert c.footprint_mm == pytest.approx((200.0, 200.0), abs=0.5)
    assert c.fits and c.problems == ()
    json.dumps(c.as_dict())  # a JSON-able record


def test_a_panel_larger_than_the_membrane_does_not_fit():
    c = check_panel(sphere_cap(0.3), default_scene())  # 600 mm square: boards beyond the 660 mm width
    assert not c.fits
    assert any("membrane" in p for p in c.problems), c.problems  # the supports cannot stand on it


def test_a_dome_is_reported_not_raised():
    c = check_panel(sphere_cap(0.1, dome=True), default_scene())  # suction makes bowls: H < 0 has no fit
    assert not c.fits and "H > 0" in c.problems[0]
    assert np.isnan(c.weingarten_rms_mm) and np.isnan(c.h0_mm)
