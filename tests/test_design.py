"""The local-global design loop against targets it can reach exactly.

A reachable target is a membrane the machine itself made: deflate with known
supports, crop the panel region, and express it in a panel frame moved by a
known pose. Starting from boards lifted or lowered by up to 0.8 mm:

* the frozen-contact loop on its own (one round, no re-simulation) must bring its
  model of the membrane within 0.01 mm of the target;
* with a trust radius (``DesignOptions.trust_radius``), rounds that each end in a
  re-simulation from scratch must bring the machine itself close to the target, and
  within 0.1 mm of what the loop believed; on this coarse CI mesh (no bands across the
  boards) the machine map jumps by about 0.05 mm, and a slow test runs the same problem
  with 4 mm bands, where the machine must verify below 0.01 mm.

Pose and pressure are held at their true values here: tilting the panel and tilting the
boards, or lifting all four boards and changing p, trade off against each other (ICP on
its own is tested in test_icp.py).

The boards themselves are not recovered: a board moved along the membrane's tangent plane
where the membrane leaves it changes the interior by far less than it moves (a near-null
direction of the forward map), so the closing measure is the re-simulated membrane.
"""
import dataclasses
import shutil

import numpy as np
import pytest

from flexmold_jax.design.icp import rotation_exp
from flexmold_jax.design import search
from flexmold_jax.design import Ablations, DesignOptions, Target, optimize_supports
from flexmold_jax.design.checkpoint import load_checkpoint, restore
from flexmold_jax.design.options import MachineSearchOptions
from flexmold_jax.design.pressure import frozen_contact_pressure
from flexmold_jax.design.step import FrozenContact, LoopState
from flexmold_jax.machine import ContactConfig, MembraneConfig, Support, deflate, default_scene, square_supports

# The loop's own mechanics on a coarse mesh, with pose and pressure held: Gauss-Newton steps on a
# rigidly following contact, every Newton step factored anew (these tests' thresholds were
# measured with exactly these settings; on this unbanded mesh the design amplifies rounding-level
# differences of the solves, docs/design.md)
GN = dict(max_steps=6, optimize_pressure=False, icp=False, rel_tol=1e-4, h0="eq7", trust_radius=None,
          reuse_factor=False, rounds=1, ablation=Ablations(optimizer="gauss-newton", contact_motion="rigid"))
FACTORED = ContactConfig(reuse_factor=False, exact_pins=False, chord_contraction=0.25)


def gn(**kw) -> DesignOptions:
    """The GN options with ``kw`` changed."""
    return DesignOptions(**{**GN, **kw})


@pytest.fixture(scope="module")
def made():
    """(true scene, its deflation)."""
    # boards 15 mm short of the corners: each moves on its own (with the closed frame the boards
    # drift along the near-null direction below until neighbours cross, and the re-simulation
    # rejects the scene)
    scene = _scene(band_edge=None)
    return scene, deflate(scene)


def _scene(band_edge):
    return default_scene(membrane=MembraneConfig(edge=0.02, coarse_edge=0.03, fine_half_size=0.16, band_edge=band_edge),
                         supports=square_supports(corner_gap=0.015), contact=FACTORED)


@pytest.fixture(scope="module")
def reachable(made):
    """(true scene, start scene with wrong boards, target)."""
    return _reachable(*made)


def _reachable(scene, truth):
    inside = (np.abs(truth.x[:, 0]) <= 0.09) & (np.abs(truth.x[:, 2]) <= 0.09)
    R_true, t_true = rotation_exp((0.01, 0.0, -0.006)), np.array([0.0, 0.0015, 0.0])
    # panel-frame points y with R_true y + t_true = the machine's membrane
    y = (truth.x[inside] - t_true) @ R_true
    lifts = (0.0008, -0.0005, 0.0004, 0.0)
    wrong = tuple(Support(tuple(map(tuple, (s.array + [0.0, d, 0.0]).tolist())), s.radius)
                  for s, d in zip(scene.supports, lifts))
    return scene, dataclasses.replace(scene, supports=wrong), Target(y, R_true, t_true)


@pytest.fixture(scope="module")
def start_deflation(reachable):
    """The start scene's deflation (the stub machines below return variants of it)."""
    return deflate(reachable[1])


@pytest.fixture(scope="module")
def frozen(reachable):
    _, start, target = reachable
    return optimize_supports(start, target, gn(verify=False))


TRUSTED = gn(rounds=4, trust_radius=1e-3, verify=True)


@pytest.fixture(scope="module")
def trusted_checkpoint(tmp_path_factory):
    return tmp_path_factory.mktemp("trusted") / "checkpoint.npz"


@pytest.fixture(scope="module")
def trusted(reachable, trusted_checkpoint):
    _, start, target = reachable
    return optimize_supports(start, target, TRUSTED, checkpoint=trusted_checkpoint)


def test_reachable_target_is_matched_by_the_frozen_model(frozen):
    assert frozen.metrics["initial"]["mae_mm"] > 0.1  # the perturbed start is far off
    assert frozen.metrics["optimized"]["mae_mm"] < 0.01  # measured 0.0004 mm
    assert frozen.verification is None and "verification" not in frozen.metrics


def test_reachable_design_verifies_in_the_machine(trusted):
    # The re-simulation with the extracted boards must be close to the target and within 0.1 mm
    # of the loop's own (frozen-contact) result: measured 0.031 mm verified, 0.066 mm optimised,
    # after 4 rounds whose radii the ratio test set to 1, 1, 1 and 2 mm (0.051 mm with the radius
    # held at 1 mm, benchmarks/trust_region.py). Without the trust radius (2 rounds) the boards
    # drifted 4-9 mm along the near-null direction and the machine verified at 0.205 mm
    # (0.519 mm at the design's pose) against 0.003 mm optimised.
    ver, opt, fixed = (trusted.metrics[k]["mae_mm"] for k in ("verification", "optimized", "verification_fixed_pose"))
    assert ver < 0.1 and abs(ver - opt) < 0.1
    assert fixed < 0.3  # measured 0.155 mm
    # keep_best: the design returned is the round whose re-simulation verified best
    verified = [r["verification"]["mae_mm"] for r in trusted.rounds]
    assert len(verified) == 4 and trusted.chosen_round == int(np.argmin(verified))
    assert trusted.metrics["verification"] is trusted.rounds[trusted.chosen_round]["verification"]
    assert verified[-1] < 0.5 * verified[0]  # the machine-in-the-loop rounds improve on the first


def test_trust_radius_bounds_the_boards(reachable, trusted):
    """Each round moves every centerline node at most its trust radius from where the round
    started, so no node ends farther from the start's than the rounds' radii added up."""
    _, start, _ = reachable
    reach = sum(r["trust_radius_m"] for r in trusted.rounds[:trusted.chosen_round + 1])
    for c, s in zip(trusted.curves, start.supports):
        assert c.shape == s.array.shape  # curve mode: the nodes are the polyline's points
        assert np.linalg.norm(c - s.array, axis=1).max() <= reach * (1 + 1e-9)


@pytest.mark.xfail(strict=True, reason="the re-simulated membrane matches, but the boards drift 3-4 mm along the "
                                       "near-null direction (trust radius 1 mm; 0.2-0.35 mm with 4 mm bands): boards "
                                       "0.1 mm off along the weakest motion move the panel by only 6 um "
                                       "(benchmarks/board_identifiability.py)")
def test_reachable_boards_are_recovered_within_0_1_mm(reachable, trusted):
    from flexmold_jax.design.curves import arc_parameter

    scene = reachable[0]
    drift = [float(np.linalg.norm(c - arc_parameter(s.array, c)[1], axis=1).max())
             for c, s in zip(trusted.curves, scene.supports)]
    assert max(drift) < 1e-4, drift


@pytest.mark.slow
def test_reachable_target_on_a_banded_mesh_verifies_below_0_01_mm():
    """The same problem with 4 mm bands across the boards. Without bands a 20 mm vertex sticks
    millimetres elsewhere on the bullnose when its load step changes (benchmarks/lift_response.py),
    which sets the noise floor of the verification above (about 0.05 mm); with bands the map is smooth.
    Measured 0.0052 mm verified (round 3 of 5), 7e-6 mm optimised, boards within 0.32 mm (started
    0.8 mm off), 452 s alone."""
    scene = _scene(band_edge=0.004)
    _, start, target = _reachable(scene, deflate(scene))
    design = optimize_supports(start, target, dataclasses.replace(TRUSTED, rounds=6))
    ver, opt = (design.metrics[k]["mae_mm"] for k in ("verification", "optimized"))
    assert ver < 0.01 and opt < 0.01, (ver, opt)


def test_objective_decreases_monotonically(frozen, trusted):
    for design in (frozen, trusted):
        for r in {h["round"] for h in design.history}:  # each round restarts from a re-simulated machine state
            D = [h["D"] for h in design.history if h["round"] == r]
            assert len(D) >= 2
            assert np.all(np.diff(D) < 0), (r, D)


def test_resume_mid_round_continues_the_same_steps(reachable, frozen, tmp_path):
    """Stopped after 3 of the 6 Gauss-Newton steps and resumed, the loop takes the same steps
    as the uninterrupted run (the damping is part of the checkpoint)."""
    _, start, target = reachable
    path = tmp_path / "checkpoint.npz"
    opts = gn(verify=False)
    optimize_supports(start, target, dataclasses.replace(opts, max_steps=3), checkpoint=path)
    resumed = optimize_supports(start, target, opts, checkpoint=path, resume=True)
    assert len(resumed.history) == len(frozen.history)
    np.testing.assert_allclose([h["D"] for h in resumed.history], [h["D"] for h in frozen.history], rtol=1e-9)
    np.testing.assert_allclose(resumed.membrane, frozen.membrane, rtol=0, atol=1e-12)


def test_resume_restores_the_best_round(reachable, trusted, trusted_checkpoint, tmp_path):
    """The checkpoint left by the 4-round run (written before the last round's verification)
    holds the best of the first three rounds; resumed, the run re-verifies the last round
    and returns the same design as without the interruption."""
    _, start, target = reachable
    verified = [r["verification"]["mae_mm"] for r in trusted.rounds]
    prog, _, _, _, best = restore(load_checkpoint(trusted_checkpoint), start, target, TRUSTED)
    assert prog.round == 3 and len(prog.rounds) == 3
    assert best.round == int(np.argmin(verified[:3])) and best.mae == min(verified[:3])
    path = tmp_path / "checkpoint.npz"
    shutil.copy(trusted_checkpoint, path)
    resumed = optimize_supports(start, target, TRUSTED, checkpoint=path, resume=True)
    np.testing.assert_allclose([r["verification"]["mae_mm"] for r in resumed.rounds], verified, rtol=1e-9)
    assert resumed.chosen_round == trusted.chosen_round
    for a, b in zip(resumed.curves, trusted.curves):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(resumed.verification.x, trusted.verification.x, rtol=0, atol=1e-12)


def test_max_restarts_ends_the_run(reachable, start_deflation):
    """With a stub machine that always makes the same membrane, no round verifies better than
    the first, so each later round is a restart; two in a row end the run. The ratio test sees
    none of the predicted decrease verified: the kept first round keeps its radius, and each
    restart's radius is a quarter of the discarded round's largest node move (a 10 mm radius does
    not bind the first step, so shrinking the radius alone would repeat the discarded round)."""
    _, start, target = reachable
    same = start_deflation
    machine = lambda scene, p=None, progress=False, record=False, inflation=None: same
    design = optimize_supports(start, target, gn(rounds=6, trust_radius=1e-2, verify=True, max_steps=1), machine=machine)
    verified = [r["verification"]["mae_mm"] for r in design.rounds]
    # (the ICP re-fit from each round's pose differs by ~1e-8 mm: not an improvement)
    assert len(verified) == 3 and np.ptp(verified) < 1e-6 and design.chosen_round == 0, verified
    radius, moved, ratio = ([r[k] for r in design.rounds] for k in ("trust_radius_m", "moved_m", "ratio"))
    assert radius[0] == 1e-2 and 0 < moved[0] < 0.9e-2, (radius, moved)  # not bound: measured 5.9 mm
    assert abs(ratio[0]) < 1e-6 and radius[1] == 1e-2, (ratio, radius)  # the machine did not move
    assert radius[2] == pytest.approx(0.25 * moved[1], rel=1e-12) and 0 < moved[2] <= radius[2] * (1 + 1e-12)


def test_a_failed_verification_discards_its_round(reachable, start_deflation):
    """A stub machine whose second verification does not settle (DeflationError): that round is
    discarded like one that verified worse (restart from the best round with a quarter of its move as
    the radius) and the design goes on to its last round, returning the first."""
    from flexmold_jax.machine.deflate import DeflationError

    _, start, target = reachable
    calls = []

    def machine(scene, p=None, progress=False, record=False, inflation=None):
        calls.append(p)
        if len(calls) == 3:  # the start, the first verification, then this one
            raise DeflationError("Newton failed at -700 Pa even with the minimum step 2 Pa")
        return start_deflation

    with pytest.warns(RuntimeWarning, match="verification failed"):
        design = optimize_supports(start, target, gn(rounds=3, trust_radius=1e-2, verify=True, max_steps=1),
                                   machine=machine)
    failed = design.rounds[1]
    assert len(design.rounds) == 3 and "Newton failed" in failed["error"] and failed["verification"] is None
    assert design.rounds[2]["trust_radius_m"] == pytest.approx(0.25 * failed["moved_m"], rel=1e-12)
    assert design.chosen_round == 0 and len(calls) == 4


def test_machine_search_runs_between_rounds_on_the_injected_machine(reachable, start_deflation):
    """With ``search.steps`` the rounds call the machine search between them, on the machine passed
    as ``machine=``: a stub that always makes the same membrane gives a zero Jacobian, so the search
    costs its 2 b = 8 difference deflations, takes no step, and the next round starts where it was."""
    _, start, target = reachable
    calls = []

    def machine(scene, p=None, progress=False, record=False, inflation=None):
        calls.append(p)
        return start_deflation

    opts = gn(rounds=2, trust_radius=1e-2, verify=True, max_steps=1, search=MachineSearchOptions(steps=2, workers=1))
    design = optimize_supports(start, target, opts, machine=machine)
    searched = design.rounds[0]["machine_search"]
    assert searched["deflations"] == 8 and searched["status"] == "converged" and searched["steps"] == []
    assert "machine_search" not in design.rounds[1]  # not after the last round
    assert len(calls) == 1 + 2 + 8  # the start, two verifications, the search's differences


def test_round_tol_stops_when_a_round_gains_too_little(made, reachable, start_deflation):
    """A stub machine whose membranes approach the target by 50, 60 and then 1 percent: with
    round_tol = 0.05 the third round's small gain ends the run (of 6 rounds)."""
    _, truth = made
    _, start, target = reachable
    off = start_deflation
    shares = iter([1.0, 0.5, 0.2, 0.198, 0.19, 0.18, 0.17])  # the start's deflation, then one per round
    machine = lambda sc, p=None, progress=False, record=False, inflation=None: dataclasses.replace(
        off, solution=dataclasses.replace(off.solution, x=truth.x + next(shares) * (off.x - truth.x)))
    opts = gn(rounds=6, trust_radius=1e-3, verify=True, round_tol=0.05, max_steps=1)
    verified = [r["verification"]["mae_mm"] for r in optimize_supports(start, target, opts, machine=machine).rounds]
    gains = -np.diff(verified) / verified[:-1]
    assert len(verified) == 3 and gains[0] > 0.05 and 0 < gains[1] < 0.05, verified


def test_final_trust_radius_bounds_the_last_rounds_moves(made, reachable, start_deflation):
    """A stub machine whose membranes approach the target round by round: the rounds before the
    last keep a radius above 0.2 mm (10 mm, then what the ratio test gives), the last one is held to final_trust_radius (0.2 mm) and moves no
    node farther than that, while the unbounded rounds move them by millimetres."""
    _, truth = made
    _, start, target = reachable
    off = start_deflation
    shares = iter([1.0, 0.5, 0.3, 0.2])  # the start's deflation, then one per round
    machine = lambda sc, p=None, progress=False, record=False, inflation=None: dataclasses.replace(
        off, solution=dataclasses.replace(off.solution, x=truth.x + next(shares) * (off.x - truth.x)))
    opts = gn(rounds=3, trust_radius=1e-2, final_trust_radius=2e-4, verify=True, max_steps=1)
    rounds = optimize_supports(start, target, opts, machine=machine).rounds
    radius, moved = ([r[k] for r in rounds] for k in ("trust_radius_m", "moved_m"))
    assert radius[0] == 1e-2 and radius[1] > 2e-4 and radius[2] == 2e-4, radius
    assert min(moved[:2]) > 1e-3 and 0 < moved[2] <= 2e-4 * (1 + 1e-12), moved


OPTAX = dict(smoothing=0.0, max_steps=4, rel_tol=0.0)


def _optax_run(reachable, start_deflation, optimizer="lbfgs", learning_rate=2e-4, **kw):
    """One round of an optax ablation on the start's own deflation (the only machine run)."""
    _, start, target = reachable
    ablation = Ablations(optimizer=optimizer, learning_rate=learning_rate, parametrization="vertex",
                         contact_motion="rigid")
    machine = lambda scene, p=None, progress=False, record=False, inflation=None: start_deflation
    return optimize_supports(start, target, gn(verify=False, ablation=ablation, **dict(OPTAX, **kw)), machine=machine)


def test_lbfgs_ablation_descends_on_the_raw_gradient(reachable, start_deflation):
    """optax L-BFGS on the raw vertex gradient (no smoothing): every one of its 4 steps lowers D,
    and the model comes closer to the target (measured 0.96 -> 0.17 mm). A wrong sign or
    pull-back of the gradient leaves no descent step, and the round ends early."""
    design = _optax_run(reachable, start_deflation)
    D = [h["D"] for h in design.history]
    assert len(D) == 5 and np.all(np.diff(D) < 0), D
    assert design.metrics["optimized"]["mae_mm"] < 0.5 * design.metrics["initial"]["mae_mm"]


def test_adam_ablation_first_step_is_the_learning_rate_per_dof(reachable, start_deflation):
    """Adam's first update is -lr g / (|g| + eps) per component (bias-corrected moments of one
    gradient), so its largest component is the learning rate, to eps / |g|."""
    lr = 5e-5
    design = _optax_run(reachable, start_deflation, optimizer="adam", learning_rate=lr, max_steps=1)
    step = design.history[1]
    assert step["halvings"] == 0 and 0.999 * lr < step["eta"] <= lr, step["eta"]


def test_pressure_search_with_the_pose_refitted_recovers_the_made_pressure(made, reachable):
    """p* (Eq. 11) on the machine's own membrane, started 400 Pa and 2 mm (in y) away from the truth.

    With the pose re-fitted inside the search the pressure and pose that made the target come
    back; with the pose held at the wrong height, p* trades the height error for a wrong pressure.
    """
    scene, truth = made
    target = reachable[2]
    moved = target.with_pose(target.R, target.t + np.array([0.0, 0.002, 0.0]))
    opts = gn(icp=True)
    model = FrozenContact(scene, truth.x, truth.pinned, truth.contact_curve, opts, search.interior_seed(moved))
    start = model.start(scene.pressure - 400.0, moved)
    start = start.replace(x=model.relax(start.x, start.p))
    found = {refit: frozen_contact_pressure(model, start, bounds=(-3000.0, -200.0), tol=1e-3, refit=refit)[0]
             for refit in (True, False)}
    refit, fixed = found[True], found[False]
    assert abs(refit.p - scene.pressure) < 0.5, refit.p
    assert np.allclose(refit.target.t, target.t, atol=1e-6) and np.allclose(refit.target.R, target.R, atol=1e-6)
    assert np.abs(refit.x - truth.x).max() < 1e-6
    assert abs(fixed.p - scene.pressure) > 50.0, fixed.p  # the held pose biases p*


def test_height_search_lowers_boards_that_stand_too_high_back_to_the_made_height(made, reachable):
    """h0 = "search" on a reachable target whose boards (and pose) start 10 mm too high.

    Raised boards tension the membrane, so it sags too little: p* wants more suction than the
    range allows and sits at its lower bound. The search lowers everything by one step, where
    the machine's own membrane and pressure come back (D ~ 0, p* inside the range), and stops.
    """
    scene, truth = made
    target = reachable[2]
    up = np.array([0.0, 0.01, 0.0])
    high = dataclasses.replace(scene, supports=tuple(Support(tuple(map(tuple, (s.array + up).tolist())), s.radius)
                                                     for s in scene.supports))
    mids = np.concatenate([0.5 * (s.array[1:] + s.array[:-1]) for s in scene.supports])
    lengths = np.concatenate([np.linalg.norm(np.diff(s.array, axis=0), axis=1) for s in scene.supports])
    made_height = lengths @ mids[:, 1] / lengths.sum()  # the arc-length centroid's height (h0)
    # the made height is the lowest the range allows: an end of h0_range is inside it, rounding or not
    opts = DesignOptions(h0="search", h0_step=0.01, h0_range=(made_height, 0.2), p_bounds=(-1200.0, -500.0),
                         p_tol=1e-3, rounds=1, max_steps=0, verify=False)
    design = optimize_supports(high, target.with_pose(target.R, target.t + up), opts)
    tried = design.h0_search
    assert [r["lift_m"] for r in tried] == [0.0, -0.01] and [r["chosen"] for r in tried] == [False, True]
    assert tried[0]["p_star_pa"] == pytest.approx(-1200.0, abs=1e-3)  # the lower bound: more suction wanted
    assert abs(tried[1]["p_star_pa"] - scene.pressure) < 0.5 and tried[1]["mae_mm"] < 1e-3
    assert tried[1]["D"] < 1e-3 * tried[0]["D"]
    np.testing.assert_allclose(design.target.t, target.t, atol=1e-6)
    assert design.h0 == pytest.approx(made_height, abs=1e-12)


def test_a_membrane_on_no_support_is_a_clear_error(made):
    scene, truth = made
    with pytest.raises(ValueError, match="touches no support"):
        FrozenContact(scene, truth.x, truth.pinned, np.full_like(truth.contact_curve, -1), DesignOptions(), (0.0, 0.0))


def test_a_failed_relaxation_at_p_star_is_an_error_not_a_missing_membrane(made, reachable, monkeypatch):
    from flexmold_jax.design import pressure

    scene, truth = made
    model = FrozenContact(scene, truth.x, truth.pinned, truth.contact_curve, gn(), (0.0, 0.0))
    state = model.start(scene.pressure, reachable[2])
    monkeypatch.setattr(pressure, "secant_minimize", lambda f, p0, *args: (p0 - 10.0, []))
    monkeypatch.setattr(FrozenContact, "relax", lambda self, x, p: None)
    with pytest.raises(RuntimeError, match="p\\* = -1010 Pa"):
        frozen_contact_pressure(model, state, refit=False)


def test_contact_follow_maps():
    from flexmold_jax.design import contact_follow

    rng = np.random.default_rng(3)
    n = rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    up, side = np.array([0.0, 1e-3, 0.0]), np.array([1e-3, 0.0, -2e-3])
    rigid, normal, hybrid = (contact_follow(n, m) for m in ("rigid", "normal", "hybrid"))
    assert np.allclose(rigid @ side, side)
    # "normal": each vertex moves along its own normal by n.delta (no tangential slip on the pipe)
    assert np.allclose(normal @ side, (n @ side)[:, None] * n)
    # "hybrid": a lift is carried whole; a horizontal move is the "normal" one
    assert np.allclose(hybrid @ up, up) and np.allclose(hybrid @ side, normal @ side)
    assert np.allclose(hybrid @ (up + side), up + (n @ side)[:, None] * n)
    with pytest.raises(ValueError, match="contact_motion"):
        contact_follow(n, "sliding")


def test_in_plane_directions_keep_flat_boards_flat():
    """curve_directions = "in_plane": every node moves within its board's plane, normal to the
    centerline; a corner node two boards share moves along both planes (their common line).
    So any combination of the directions leaves each (tilted) board in its plane."""
    from flexmold_jax.design.parametrization import curve_nodes, in_plane_bases, normal_bases

    tilt = rotation_exp((0.03, 0.0, 0.0))  # boards 1.7 degrees off vertical, as Weingarten planes are
    curves = [s.array @ tilt.T for s in square_supports()]
    nodes, ids, chain = curve_nodes(curves)
    assert nodes.shape[0] == sum(len(c) for c in curves) - 4  # the four corners are shared
    Q = in_plane_bases(curves, nodes, ids, normal_bases(nodes, chain))[:, :, 0]
    assert np.allclose(np.linalg.norm(Q, axis=1), 1.0) and np.all(Q[:, 1] > 0.99)
    moved = nodes + np.random.default_rng(1).normal(size=(nodes.shape[0], 1)) * 1e-3 * Q
    for c, i in zip(curves, ids):
        n = np.linalg.svd(c - c.mean(0))[2][-1]
        assert np.abs((moved[i] - c.mean(0)) @ n).max() < 1e-12  # still in the plane
        d = np.diff(c, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t = d[:-1] + d[1:]  # the tangent at the inner nodes: the mean chord direction
        # (the ends are corners, which move along the planes' common line)
        assert np.abs(np.einsum("ij,ij->i", Q[i][1:-1], t)).max() < 1e-12


def test_trust_radius_bounds_every_node_and_keeps_small_steps():
    """Whatever steps are proposed, no centerline node leaves the ball of the trust radius around
    the round's start; a step that stays inside it is taken unchanged."""
    import scipy.sparse as sp

    from flexmold_jax.design.parametrization import Parametrization

    rng = np.random.default_rng(5)
    nodes0 = rng.normal(size=(12, 3))
    model = FrozenContact.__new__(FrozenContact)  # what try_move needs, without a machine run
    model.opts, model.radius = DesignOptions(), 1e-3
    model.param = Parametrization(np.arange(0), None, None, nodes0, None, None, sp.csr_matrix((0, 36)), None, None)
    model.relax, model.objective = (lambda x, p: x), (lambda x, target: 0.0)
    state = LoopState(np.zeros((4, 3)), 0.0, None, nodes0.copy())
    small = rng.normal(size=(12, 3)) * 1e-4
    state, D = model.try_move(state, small, 1.0)
    assert D == 0.0 and np.allclose(state.nodes, nodes0 + small, rtol=0, atol=1e-15)
    for _ in range(30):
        state = model.try_move(state, rng.normal(size=(12, 3)) * 2e-3, 1.0)[0]
        assert np.linalg.norm(state.nodes - nodes0, axis=1).max() <= 1e-3 * (1 + 1e-12)
    assert np.linalg.norm(state.nodes - nodes0, axis=1).max() > 0.99e-3  # the bound is reached


@pytest.mark.parametrize("bad, match", [(dict(trust_radius=-1e-3), "trust_radius"),
                                        (dict(trust_radius="1 mm"), "trust_radius"),
                                        (dict(max_restarts=-1), "max_restarts"),
                                        (dict(max_restarts=1.5), "max_restarts"),
                                        (dict(max_restarts=True), "max_restarts"),
                                        (dict(ablation=Ablations(parametrization="vertex")), "curve"),
                                        (dict(pressure_each_round=1), "pressure_each_round"),
                                        (dict(h0="high"), "h0"), (dict(h0=True), "h0"),
                                        (dict(h0_step=0.0), "h0_step"),
                                        (dict(h0_range=(0.1, 0.05)), "h0_range"),
                                        (dict(h0="search", optimize_pressure=False), "optimize_pressure"),
                                        (dict(round_tol=1.0), "round_tol"), (dict(round_tol=-0.1), "round_tol"),
                                        (dict(trust_radius=None, final_trust_radius=1e-3), "final_trust_radius"),
                                        (dict(trust_radius=2e-3, rounds=1, final_trust_radius=1e-3), "rounds >= 2"),
                                        (dict(trust_radius=2e-3, final_trust_radius=-1e-3), "final_trust_radius"),
                                        (dict(ablation="gauss-newton"), "Ablations"),
                                        (dict(objective_power=1.5), "objective_power"),
                                        (dict(objective_power=True), "objective_power"),
                                        (dict(search=dict(steps=2)), "MachineSearchOptions")])
def test_design_options_reject_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        DesignOptions(**bad)


@pytest.mark.parametrize("bad, match", [(dict(pressure_pose="joint"), "pressure_pose"),
                                        (dict(optimizer="sgd"), "optimizer"),
                                        (dict(contact_motion="sliding"), "contact_motion"),
                                        (dict(contact_motion="history", parametrization="vertex"), "history"),
                                        (dict(icp_dofs="two"), "icp_dofs"),
                                        (dict(trust_update="grow"), "trust_update")])
def test_ablations_reject_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        Ablations(**bad)


def test_zero_trust_radius_and_restarts_mean_no_limit():
    """TOML has no null: 0 switches the trust radius and the restart limit off."""
    opts = DesignOptions(trust_radius=0, max_restarts=0)
    assert opts.trust_radius is None and opts.max_restarts is None
