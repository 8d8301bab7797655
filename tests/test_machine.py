"""The machine scene: contact, symmetry, sub-problems, sensor mode, analytic references, bad scenes."""
import importlib
from dataclasses import replace

import numpy as np
import pytest

import flexmold_jax as fm
from flexmold_jax.config import ConfigError, load_scene
from flexmold_jax.machine import (DeflationError, MachineScene, MembraneConfig, Schedule, Sensor, Support, deflate,
                                  default_scene, height_at, interior_problem, segment_distances,
                                  solve_interior, square_supports)

COARSE = MembraneConfig(edge=0.02, coarse_edge=None, band_edge=None)  # 34 x 45 nodes: fast, and mirror-symmetric in z (odd node count)


@pytest.fixture(scope="module")
def scene():
    return default_scene(membrane=COARSE)


@pytest.fixture(scope="module")
def result(scene):
    return deflate(scene)


def test_deflation_respects_the_pipes_and_pins_for_good(scene, result):
    assert result.solution.converged and result.pressure == scene.pressure
    d, _, _ = segment_distances(result.x, scene.segments[0])
    assert d.min() >= scene.contact_radius() - 1e-6
    assert result.contact.sum() > 20 and len(result.events) == result.contact.sum()
    for ev in result.events:  # no slip: a vertex stays where it was projected
        assert np.array_equal(result.x[ev["vertex"]], ev["position"])
        d_ev = segment_distances(np.asarray([ev["position"]]), scene.segments[0])[0][0]
        assert abs(d_ev - scene.contact_radius()) < 1e-6  # projected onto the pipe surface
    assert np.array_equal(result.x[scene.mesh.boundary_vertex], scene.mesh.V_rest[scene.mesh.boundary_vertex])
    pressures = [s["pressure"] for s in result.steps]
    assert np.all(np.diff(pressures) < 0) and pressures[-1] == scene.pressure


def test_final_state_is_the_core_pinned_equilibrium(scene, result):
    sol = fm.solve_equilibrium(scene.mesh, scene.material_model, result.x, result.pinned, scene.pressure,
                               scene.gravity)
    assert sol.converged and np.abs(sol.x - result.x).max() < 1e-9


def test_factor_reuse_gives_the_same_deflation(scene):
    """contact.reuse_factor (chord steps with a carried factor, newly pinned DOFs by the factor's
    own rows) against a factorisation at every Newton step: the same contact set and the same
    membrane to well within 1e-6 m (the loose intermediate tolerance moves it by ~3e-8 m).

    (With ``exact_pins``, the default, a group of contacts on this coarse unbanded mesh sticks one
    load step later, and millimetres elsewhere on the bullnose: docs/machine.md.)"""
    from dataclasses import replace

    from flexmold_jax.machine import ContactConfig

    plain = deflate(replace(scene, contact=ContactConfig(reuse_factor=False)))
    r = deflate(replace(scene, contact=ContactConfig(reuse_factor=True, exact_pins=False, chord_contraction=0.25)))
    assert np.array_equal(r.pinned, plain.pinned) and np.array_equal(r.contact_curve, plain.contact_curve)
    assert np.abs(r.x - plain.x).max() < 1e-6
    assert r.solution.converged and len(r.steps) == len(plain.steps)


@pytest.mark.parametrize("dy", [-0.01, 0.04])
def test_a_replayed_inflation_gives_the_run_from_scratch(scene, result, dy):
    """The inflation does not depend on the supports: a run of other boards (lower, or higher, so
    that the replay must solve on to a higher inflation pressure) that replays ``result``'s
    inflation gives the run from scratch to the last digit, carried factor included, without
    solving the replayed states again."""
    lifted = replace(scene, supports=tuple(Support(tuple(map(tuple, (s.array + [0, dy, 0]).tolist())), s.radius)
                                           for s in scene.supports))
    fresh = deflate(lifted)
    replayed = deflate(lifted, inflation=result.inflation)
    assert np.array_equal(replayed.x, fresh.x) and np.array_equal(replayed.pinned, fresh.pinned)
    assert replayed.inflate_pressure == fresh.inflate_pressure
    assert (fresh.inflate_pressure > result.inflate_pressure) == (dy > 0)  # the higher boards need more
    solved = len(fresh.inflation.states) - len(result.inflation.states)
    assert len(replayed.inflation.states) == max(len(fresh.inflation.states), len(result.inflation.states))
    assert (solved > 0) == (dy > 0)
    with pytest.raises(ValueError, match="another membrane"):
        deflate(replace(scene, gravity=9.0), inflation=result.inflation)


def test_mirror_symmetric_scene_gives_mirror_symmetric_membrane(scene, result):
    V = scene.mesh.V_rest
    key = {tuple(np.round(v, 9)): i for i, v in enumerate(V)}
    mirror = np.array([key[tuple(np.round(v * [1, 1, -1], 9))] for v in V])
    faces = {tuple(sorted(f)) for f in scene.mesh.F.tolist()}
    assert all(tuple(sorted(mirror[f])) in faces for f in scene.mesh.F.tolist()), "mesh must be z-symmetric"
    x = result.x
    assert np.abs(x[mirror] * [1, 1, -1] - x).max() <= 1e-9
    assert np.array_equal(result.pinned[mirror], result.pinned)


def _flat_ring_scene(**kw):
    """Flat boards 30 mm up (a flat ring), 4 mm vertex spacing across them."""
    ring = square_supports(height=0.03, sag_radius=1e9)
    return default_scene(membrane=MembraneConfig(edge=0.02, coarse_edge=None, band_edge=0.004).with_bands(ring),
                         supports=ring, **kw)


def test_flat_ring_gives_the_plain_pinned_static_solve():
    """Flat boards 30 mm up, deflated to -600 Pa, 4 mm vertex spacing across the boards.

    The membrane rests on top of all four boards (every contact above the centerlines) and the
    result is the plain static solve with that pinned set. Without the test of the vertex paths
    (``schedule.path_spacing = None``) the load steps carry the membrane through every board (a
    slow test below).
    """
    sc = _flat_ring_scene()
    r = deflate(sc, p=-600.0)
    assert min(np.sum(r.contact_curve == i) for i in range(4)) > 0
    sol = fm.solve_equilibrium(sc.mesh, sc.material_model, r.x, r.pinned, -600.0, sc.gravity)
    assert np.abs(sol.x - r.x).max() < 1e-9
    ys = np.array([ev["position"][1] for ev in r.events])
    assert np.all(ys > 0.03)  # the membrane lies on top of the flat boards


@pytest.mark.slow
def test_without_the_path_test_the_load_steps_carry_the_membrane_through_flat_boards():
    """The control of the test above (a whole second deflation, so out of CI)."""
    sc = _flat_ring_scene(schedule=Schedule(path_spacing=None))
    blind = deflate(sc, p=-600.0)
    assert not blind.contact.any() and np.all(blind.x[sc.panel_mask(), 1] < 0.03 - 0.0065)  # through the boards


def test_outside_bands_names_the_boards_that_left_their_bands():
    """Strips (and the grid layout's bands) reach 15 mm either side of the boards they were placed
    around: a board moved 10 mm across, plus a 6.5 mm contact reach, leaves its strip; one moved
    5 mm stays inside."""
    ring = square_supports()
    shifts = ([-0.01, 0, 0], [0, 0, -0.005], [0.01, 0, 0], [0, 0, 0])
    moved = tuple(Support(tuple(map(tuple, (s.array + d).tolist())), s.radius) for s, d in zip(ring, shifts))
    for layout in ("strips", "grid"):
        m = MembraneConfig(layout=layout).with_bands(ring)
        assert m.outside_bands(ring, 0.0065) == ()
        assert m.outside_bands(moved, 0.0065) == (0, 2)
        assert m.outside_bands(moved, 0.0) == ()
    assert MembraneConfig(band_edge=None).outside_bands(moved, 0.0065) == ()


def test_interior_subproblem_reproduces_the_full_solve(scene, result):
    mat = scene.material_model
    prob = interior_problem(scene.mesh, result.pinned)
    assert prob.free.sum() > 10 and prob.dof_reduction > 3
    same = solve_interior(prob, mat, scene.mesh.V_rest * 0 + result.x, scene.pressure, scene.gravity)
    assert same.converged and np.abs(same.x - result.x).max() < 1e-9
    # after a pressure change the outside would move a little: compare with a full re-solve
    p2 = scene.pressure - 50.0
    full = fm.solve_equilibrium(scene.mesh, mat, result.x, result.pinned, p2, scene.gravity)
    inner = solve_interior(prob, mat, result.x, p2, scene.gravity)
    diff = np.abs(full.x[prob.free] - inner.x[prob.free]).max()
    print(f"interior vs full after a 50 Pa change: {diff:.2e} m, DOF reduction {prob.dof_reduction:.1f}x")
    assert diff < 1e-6


def test_a_carried_factor_re_solves_to_the_same_equilibria(scene, result):
    """The design loop's relaxations with one FactorReuse (``reuse=`` of solve_interior and
    solve_equilibrium): a pressure sequence re-solved with it reaches the same equilibria as
    without (both stop at the same tolerance) and, after the first, takes chord steps and factors
    less. Carried from an equilibrium's exact Hessian (``EquilibriumContext.carry``, what the
    loop does after each gradient), the next re-solve does too."""
    from flexmold_jax.solve import FactorReuse

    mat, prob = scene.material_model, interior_problem(scene.mesh, result.pinned)
    cases = {"interior": (prob.mesh, ~prob.free, lambda x, p, **k: solve_interior(prob, mat, x, p, scene.gravity, **k)),
             "full": (scene.mesh, result.pinned, lambda x, p, **k: fm.solve_equilibrium(
                 scene.mesh, mat, x, result.pinned, p, scene.gravity, **k))}
    pressures = scene.pressure - np.array([20.0, 40.0, 60.0])
    for name, (mesh, pinned, solve) in cases.items():
        reuse = FactorReuse()
        carried = [solve(result.x, p, reuse=reuse) for p in pressures]  # (in turn: sparsax keeps one factor)
        fresh = [solve(result.x, p) for p in pressures]
        for c, f in zip(carried, fresh):
            assert c.converged and f.converged and np.abs(c.x - f.x).max() < 1e-10, name
            assert f.stats["factorizations"] > 0
        for c, f in zip(carried[1:], fresh[1:]):
            assert c.stats["reused"] > 0 and c.stats["factorizations"] < f.stats["factorizations"], (name, c.stats)
        at = fm.solve_equilibrium(mesh, mat, fresh[0].x, pinned, pressures[0], scene.gravity, check_stability=True)
        reuse = FactorReuse()
        assert at.context.carry(reuse)
        nxt = solve(fresh[0].x, pressures[1], reuse=reuse)
        assert nxt.stats["reused"] > 0 and nxt.stats["factorizations"] < fresh[1].stats["factorizations"], name
        assert np.abs(nxt.x - fresh[1].x).max() < 1e-10


def test_interior_requires_a_closed_ring(scene):
    with pytest.raises(ValueError, match="not closed"):
        interior_problem(scene.mesh, scene.mesh.boundary_vertex)


def test_sensor_mode_reaches_the_height_and_reports_the_pressure(scene, result):
    x0 = result.x
    h_final = float(height_at(x0, scene.mesh.F, [[0.0, 0.0]])[0])
    target = h_final + 0.002  # a little less deflated than at -1000 Pa
    r = deflate(scene, sensor=Sensor(0.0, 0.0, target))
    assert abs(r.sensor_height - target) <= 1e-6
    assert scene.pressure < r.pressure < 0
    check = deflate(scene, p=r.pressure)
    assert abs(float(height_at(check.x, scene.mesh.F, [[0.0, 0.0]])[0]) - target) < 2e-5


def test_simply_supported_plate_matches_kirchhoff_small_deflection():
    # No supports, boundary pinned, tiny pressure: w << h, the linear plate regime.
    # Midedge-average bending with II = 0 on boundary edges is a simply supported
    # plate; Timoshenko & Woinowsky-Krieger Table 8: w_max = 0.00406 q a^4 / D (square).
    # On the regular mesh the discrete value converges to it (n = 21, 41, 61:
    # 0.957, 0.978, 0.985 of it); n = 41 is within 2.3 %, we allow 4 %.
    mat = fm.Material(E=1.2e6, nu=0.3, h=3e-3, rho=0.0)
    D = mat.E * mat.h**3 / (12 * (1 - mat.nu**2))
    mesh = fm.rectangle(0.2, 0.2, 41, 41, pattern="regular")
    w = []
    for p in (0.01, 0.02):
        sol = fm.solve_equilibrium(mesh, mat, mesh.V_rest, mesh.boundary_vertex, p=p, g=0.0, tol=3e-13)
        assert sol.converged
        w.append(sol.x[:, 1].max())
    ref = 0.00406 * 0.01 * 0.2**4 / D
    assert abs(w[0] / ref - 1) < 0.04
    assert abs(w[1] / w[0] - 2) < 1e-3  # linear regime


def test_scene_toml_round_trip_and_strictness(tmp_path):
    good = tmp_path / "scene.toml"
    good.write_text('pressure = -800.0\n[membrane]\nedge = 0.02\n[square]\nhalf = 0.12\nheight = 0.04\n')
    sc = load_scene(good)
    assert sc.pressure == -800.0 and sc.membrane.edge == 0.02 and len(sc.supports) == 4
    assert np.isclose(sc.supports[0].array[:, 0], 0.12).all()
    bad = tmp_path / "bad.toml"
    bad.write_text('pressure = -800.0\nunknown_key = 1\n[square]\n')
    with pytest.raises(ConfigError, match="unknown_key"):
        load_scene(bad)
    bad.write_text('pressure = "low"\n[square]\n')
    with pytest.raises(ConfigError, match="pressure"):
        load_scene(bad)
    bad.write_text('[membrane]\nedge = -1.0\n[square]\n')
    with pytest.raises(ConfigError, match="edge"):
        load_scene(bad)


def _line(p, q, n=5):
    return tuple(map(tuple, np.linspace(p, q, n).tolist()))


@pytest.mark.parametrize("supports, match", [
    ((Support(_line([0.4, 0.0, 0.0], [0.1, 0.0, 0.0])),), "footprint"),
    ((Support(_line([-0.1, 0.0, 0.0], [0.1, 0.0, 0.0])), Support(_line([0.0, 0.0, -0.1], [0.0, 0.0, 0.1]))), "cross"),
    ((Support(_line([-0.1, 0.5, 0.0], [0.1, 0.5, 0.0])),), "max_support_height"),
])
def test_bad_scenes_are_rejected(supports, match):
    with pytest.raises(ValueError, match=match):
        MachineScene(supports=supports)


def test_bad_support_values_are_rejected():
    with pytest.raises(ValueError, match=r"points\[0\]\[1\] must be a number in \[-5, 5\] m, found nan"):
        Support(((0.0, float("nan"), 0.0), (0.1, 0.0, 0.0)))
    with pytest.raises(ValueError, match="radius"):
        Support(((0.0, 0.0, 0.0), (0.1, 0.0, 0.0)), radius=-0.005)


def test_chord_contraction_is_checked_and_reaches_the_carried_factor():
    from flexmold_jax.machine.scene import ContactConfig

    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="chord_contraction"):
            ContactConfig(chord_contraction=bad)
    deflate_module = importlib.import_module("flexmold_jax.machine.deflate")  # (the package exports the function)
    scene = default_scene()
    run = deflate_module.MachineRun(replace(scene, contact=ContactConfig(chord_contraction=0.3)))
    assert run.reuse.contraction == 0.3
    assert deflate_module.MachineRun(replace(scene, contact=ContactConfig(reuse_factor=False))).reuse is None


def test_supports_the_inflation_cannot_clear_give_a_clear_error():
    sc = default_scene(membrane=COARSE, supports=square_supports(height=0.12),
                       schedule=Schedule(inflate_pressure=50.0, max_inflate_pressure=100.0))
    with pytest.raises(DeflationError, match="does not clear"):
        deflate(sc)


def test_penetration_limit_is_the_strips_row_gap_unless_set():
    """A row one spacing b beyond the contact line stands about b^2 / (2R) off the pipe: that is how deep a
    load step may go (at most 0.3 mm, and 0.3 mm without strips); an explicit schedule value wins."""
    R = 0.005 + 0.003 / 2
    assert default_scene().penetration_limit == pytest.approx(MembraneConfig().band_edge ** 2 / (2 * R))
    assert default_scene(membrane=MembraneConfig(band_edge=0.004)).penetration_limit == 3e-4
    assert default_scene(membrane=COARSE).penetration_limit == 3e-4
    assert default_scene(schedule=Schedule(max_penetration=1e-4)).penetration_limit == 1e-4
    with pytest.raises(ValueError, match="max_penetration"):
        Schedule(max_penetration=-1e-4)


def test_edge_test_depth_spares_the_strips_chords_but_not_a_coarse_mesh():
    """On strips a chord between two rows on a pipe dips in by b^2 / (8R) < 0.1 mm, so edges count only
    deeper than that; without strips (cells larger than the pipe) every edge through a pipe counts."""
    from flexmold_jax.machine import ContactConfig

    R = 0.005 + 0.003 / 2
    assert MembraneConfig().band_edge ** 2 / (8 * R) < default_scene().edge_depth == 1e-4
    assert default_scene(membrane=COARSE).edge_depth == 0.0
    assert default_scene(contact=ContactConfig(edge_depth=0.0)).edge_depth == 0.0
