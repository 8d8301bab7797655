"""Panel library against the paper's curvature ranges (Sec. 6) and its facade layout."""
import numpy as np
import pytest

from flexmold_jax import panels
from flexmold_jax.geometry import BSplineSurface

TEST_PANELS = ["TP1", "TP2", "TP3", "TP4"]
FACADE = [f"P{k}" for k in range(1, 10)]


@pytest.fixture(scope="module")
def table():
    return {row["name"]: row for row in panels.summary()}


def test_names_and_panel_objects():
    assert panels.names() == TEST_PANELS + FACADE
    for name in panels.names():
        p = panels.get(name)
        assert p.name == name and isinstance(p.surface, BSplineSurface)
        X = np.asarray(p.surface(*p.surface.grid(11))).reshape(-1, 3)
        np.testing.assert_allclose(X[:, [0, 2]].min(0), [-0.1025, -0.1025], atol=1e-12)  # 205 x 205 mm
        np.testing.assert_allclose(X[:, [0, 2]].max(0), [0.1025, 0.1025], atol=1e-12)
        assert float(p.surface.normal(0.5, 0.5)[1]) > 0.5  # normal up
    with pytest.raises(ValueError, match="unknown panel 'TP9'"):
        panels.get("TP9")


@pytest.mark.parametrize("name", TEST_PANELS)
def test_test_panel_K_ranges_match_paper(table, name):
    lo, hi = panels.PAPER_K_RANGES[name]
    row = table[name]
    assert row["K_min"] == pytest.approx(lo, rel=0.05)
    assert row["K_max"] == pytest.approx(hi, rel=0.05)


def test_test_panel_mean_curvature_sides(table):
    for name in ("TP1", "TP2", "TP3"):  # fabricable by deflation: H > 0 with the upward normal
        assert table[name]["H_min"] > 0
    assert table["TP4"]["H_min"] < 0 < table["TP4"]["H_max"]  # side change of the H normal


def test_facade_ranges_mixed_panels_and_near_developable_P8(table):
    rows = [table[n] for n in FACADE]
    lo, hi = panels.PAPER_K_RANGES["facade"]
    assert min(r["K_min"] for r in rows) == pytest.approx(lo, rel=0.05)
    assert max(r["K_max"] for r in rows) == pytest.approx(hi, rel=0.05)
    assert sum(r["mixed_sign"] for r in rows) == 7
    p8 = table["P8"]
    assert p8["gauss_image_area"] == pytest.approx(panels.PAPER_P8_GAUSS_AREA, rel=0.2)
    assert p8["gauss_image_area"] == min(r["gauss_image_area"] for r in rows)
    assert abs(p8["integral_K"]) == pytest.approx(p8["gauss_image_area"], rel=1e-9)  # single-signed


def test_P8_gauss_image_area_from_normals():
    """Independent of the K formula: area of the image of the normals on the unit sphere."""
    s = panels.get("P8").surface
    U, V = s.grid(201)
    n = np.asarray(s.normal(U, V))

    def spherical_area(a, b, c):  # Van Oosterom-Strackee
        num = np.abs(np.sum(a * np.cross(b, c), -1))
        den = 1 + np.sum(a * b, -1) + np.sum(b * c, -1) + np.sum(c * a, -1)
        return 2 * np.arctan2(num, den)

    a, b, c, d = n[:-1, :-1], n[1:, :-1], n[1:, 1:], n[:-1, 1:]
    area = np.sum(spherical_area(a, b, c) + spherical_area(a, c, d))
    assert area == pytest.approx(panels.summary(["P8"])[0]["gauss_image_area"], rel=1e-3)


def test_facade_panels_tile_the_design_surface():
    facade = panels.facade_surface()
    t = np.linspace(0, 1, 7)
    for name in FACADE:
        p = panels.get(name)
        pts = np.asarray(p.surface(t[:, None], t[None, :])) + np.asarray(p.offset)
        # the same (x, z) on the facade: u ~ x, v ~ -z over [-307.5, 307.5] mm
        uf = (pts[..., 0] + 0.3075) / 0.615
        vf = (0.3075 - pts[..., 2]) / 0.615
        np.testing.assert_allclose(pts, np.asarray(facade(uf, vf)), atol=1e-12)
    # numbering: P1 top-left (-x, -z), P3 bottom-left, P7 top-right, P5 centre
    assert panels.get("P1").offset[0] < 0 and panels.get("P1").offset[2] < 0
    assert panels.get("P3").offset[2] > 0 and panels.get("P7").offset[0] > 0
    assert panels.get("P5").offset[0] == 0 and panels.get("P5").offset[2] == 0
