"""The design's corrections by the machine itself: plan moves, corner trimming, the machine search.

The search is checked on a cheap machine stand-in passed as ``machine=`` (no membrane is solved):
a surface whose shape depends smoothly and nonlinearly on where the boards stand in plan, and a
target made by the same stand-in with the boards moved by known amounts. Gauss-Newton on the
stand-in must find those moves; a stand-in that answers differently from its own linearisation
must make the ratio test shrink the radius.
"""

import numpy as np
import pytest

from flexmold_jax.design import DesignOptions, Target
from flexmold_jax.design.options import MachineSearchOptions
from flexmold_jax.experiment import design_options_from_dict, design_overrides
from flexmold_jax.design.board_moves import plan_moves
from flexmold_jax.design.machine_search import machine_residual, machine_search
from flexmold_jax.design.search import with_curves
from flexmold_jax.geometry.polyline import closest_on_polyline, trim_at_crossings
from flexmold_jax.machine import MembraneConfig, default_scene, square_supports
from flexmold_jax.machine.deflate import DeflationResult
from flexmold_jax.solve.solution import Solution, Status

COARSE = MembraneConfig(edge=0.02, coarse_edge=0.04, fine_half_size=0.16, band_edge=None)


def _arrays(scene):
    return [s.array for s in scene.supports]


def test_plan_moves_are_rigid_horizontal_motions_of_each_board():
    curves = _arrays(default_scene(membrane=COARSE))
    moves = plan_moves(curves)
    np.testing.assert_array_equal(np.concatenate(moves.apply(np.zeros(moves.size))), np.concatenate(curves))
    u = np.zeros(moves.size)
    u[0], u[3] = 0.002, 0.001  # board 0 moved across by 2 mm, board 1 turned by 1 mm at its ends
    moved = moves.apply(u)
    d0 = moved[0] - curves[0]
    np.testing.assert_allclose(d0, np.tile(0.002 * moves.across[0], (len(d0), 1)), atol=1e-15)
    centre = np.mean([c.mean(0) for c in curves], axis=0)
    assert moves.across[0] @ (curves[0].mean(0) - centre) > 0 and moves.across[0][1] == 0  # outward, level
    d1 = moved[1] - curves[1]
    np.testing.assert_allclose(d1[:, 1], 0.0, atol=1e-15)  # heights kept
    chord = 2 * moves.half[1] * np.sin(0.001 / (2 * moves.half[1]))  # ends travel 1 mm along their arcs
    np.testing.assert_allclose(np.linalg.norm(d1[[0, -1]], axis=1), chord, rtol=1e-12)
    seg = lambda c: np.linalg.norm(np.diff(c, axis=0), axis=1)
    np.testing.assert_allclose(seg(moved[1]), seg(curves[1]), rtol=1e-12)  # rigid
    for c, m in zip(curves[2:], moved[2:]):
        np.testing.assert_array_equal(c, m)
    with pytest.raises(ValueError, match="each of the 4 boards"):
        moves.apply(np.zeros(3))


def test_boards_crossing_at_a_corner_are_trimmed_to_meet_there():
    a, b = _arrays(default_scene(membrane=COARSE))[:2]  # x = 0.13 and z = 0.13, meeting at a corner
    a2 = a + [0.004, 0.0, 0.0]  # pushed outward, its end run on past b ...
    a2[-1] += [0.0, 0.0, 0.01]
    b2 = b.copy()
    b2[-1] += [0.01, 0.0, 0.0]  # ... and b's end run on past a
    with pytest.raises(ValueError, match="cross"):
        with_curves(default_scene(membrane=COARSE), [a2, b2] + _arrays(default_scene(membrane=COARSE))[2:])
    ta, tb = trim_at_crossings([a2, b2])
    np.testing.assert_allclose(ta[-1][[0, 2]], [0.134, 0.13], atol=1e-12)  # cut where they cross ...
    np.testing.assert_allclose(tb[-1][[0, 2]], [0.134, 0.13], atol=1e-12)  # ... and meeting end to end
    np.testing.assert_array_equal(ta[0], a2[0])  # the far ends stay
    # each keeps its own centerline (the trimmed points lie on the original polylines) and heights
    for t, c in ((ta, a2), (tb, b2)):
        assert closest_on_polyline(c, t).distance.max() < 1e-12
        assert len(t) <= len(c) + 1
    rest = _arrays(default_scene(membrane=COARSE))[2:]
    with_curves(default_scene(membrane=COARSE), [ta, tb] + rest)  # a valid machine now
    for c, t in zip(_arrays(default_scene(membrane=COARSE)), trim_at_crossings(_arrays(default_scene(membrane=COARSE)))):
        np.testing.assert_array_equal(c, t)  # boards that meet end to end are left alone


class StandIn:
    """A machine stand-in: the rest mesh lifted to a surface that each board shapes through its
    plan distance to the membrane point, h(X) = sum_i A exp(-d_i(X)^2 / L^2) - B |X|^2 (+ a
    quadratic in the moves that its linearisation misses, scaled by ``bend``). Counts its runs."""

    def __init__(self, base, bend=0.0):
        self.base, self.bend, self.runs = base, bend, 0

    def __call__(self, scene, p=None, progress=False, record=False, inflation=None):
        self.runs += 1
        V = scene.mesh.V_rest
        h = -0.8 * (V[:, 0] ** 2 + V[:, 2] ** 2)
        for s, s0 in zip(scene.supports, self.base):
            d = closest_on_polyline(s.array[:, [0, 2]], V[:, [0, 2]]).distance
            h = h + 0.01 * np.exp(-(d / 0.12) ** 2)
            shift = np.linalg.norm(s.array[:, [0, 2]] - s0[:, [0, 2]], axis=1).mean()
            h = h + self.bend * shift**2 * np.exp(-(d / 0.12) ** 2)
        x = V + np.outer(h, [0.0, 1.0, 0.0])
        n = len(V)
        return DeflationResult(Solution(x, Status.CONVERGED, 0, 0.0, 0.0), np.zeros(n, bool), np.full(n, -1),
                               -1000.0 if p is None else p, -100.0)


@pytest.fixture(scope="module")
def stand_in_problem():
    scene = default_scene(membrane=COARSE, supports=square_supports(corner_gap=0.02))
    moves = plan_moves(_arrays(scene))
    u_true = np.array([0.0015, 0.0, -0.001, 0.0008, 0.0, -0.0006, 0.001, 0.0])
    truth = StandIn(_arrays(scene))(with_curves(scene, moves.apply(u_true)))
    x = np.asarray(truth.x)
    inside = (np.abs(x[:, 0]) <= 0.09) & (np.abs(x[:, 2]) <= 0.09)
    return scene, moves, u_true, Target(x[inside])


def test_machine_search_finds_the_plan_moves_on_a_stand_in(stand_in_problem):
    scene, moves, u_true, target = stand_in_problem
    machine = StandIn(_arrays(scene))
    start = machine(scene)
    res = machine_search(machine, scene, start, target, -1000.0, step=5e-4, radius=2e-3, evaluations=6,
                         tol=1e-6, workers=2)
    assert res.start.D > 0 and res.best.D < 1e-3 * res.start.D, (res.start.D, res.best.D, res.steps)
    np.testing.assert_allclose(res.best.u, u_true, atol=1e-4)
    # 2 b difference deflations, then one per step; the record agrees with the machine's count
    assert res.deflations == machine.runs - 1 == moves.size + len(res.steps)
    # the best design's residual is the machine's own at its curves (nothing cached or predicted)
    again = machine_residual(machine(res.best.scene), res.best.scene, res.best.target)[0]
    np.testing.assert_allclose(again, res.best.r, atol=1e-12)


def test_ratio_test_shrinks_the_radius_where_the_linear_model_is_wrong(stand_in_problem):
    scene, _, _, target = stand_in_problem
    machine = StandIn(_arrays(scene), bend=4e3)  # strongly curved: the forward-difference model overshoots
    res = machine_search(machine, scene, machine(scene), target, -1000.0, step=5e-4, radius=4e-3, evaluations=4,
                         tol=0.0, workers=1)
    steps = res.steps
    bad = [k for k, s in enumerate(steps[:-1]) if not (s["accepted"] and s["ratio"] >= 0.25)]
    assert bad, steps  # the stand-in disagrees with its linearisation somewhere ...
    for k in bad:  # ... and each such step shrinks the next radius to a quarter of its own size
        size = np.max(np.abs(np.asarray(steps[k]["u"]) - (np.zeros(8) if k == 0 else _taken(steps, k))))
        assert steps[k + 1]["radius_m"] == pytest.approx(0.25 * size, rel=1e-9)
    assert res.best.D <= res.start.D


def _taken(steps, k):
    """The coefficients the search stood at before step k (the last accepted step's)."""
    acc = [s for s in steps[:k] if s["accepted"]]
    return np.asarray(acc[-1]["u"]) if acc else np.zeros(len(steps[0]["u"]))


@pytest.mark.parametrize("bad, match", [(dict(steps=-1), "steps"), (dict(steps=1.0), "steps"),
                                        (dict(fd_step=0.0), "fd_step"), (dict(radius=0.1), "radius"),
                                        (dict(tol=1.0), "tol"), (dict(workers=0), "workers")])
def test_machine_search_options_reject_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        MachineSearchOptions(**bad)


def test_machine_search_is_configured_as_a_nested_table():
    """``[design.search]`` in a config and ``--design search={...}`` on a command line change only the
    fields given; an unknown key is refused by name."""
    assert DesignOptions().search.steps == 0  # off by default: measured to gain little for its cost
    opts = design_options_from_dict({"search": {"steps": 3, "radius": 0.003}})
    assert opts.search == MachineSearchOptions(steps=3, radius=0.003)
    assert design_overrides(["search={steps=4}"], DesignOptions())["search"] == MachineSearchOptions(steps=4)
    with pytest.raises(ValueError, match="stepz"):
        design_overrides(["search={stepz=4}"], DesignOptions())
