"""Options of the inverse design (paper Sec. 4.2-5.4), with the recommended settings as defaults.

:class:`DesignOptions` holds what a user chooses: how many rounds and steps,
the trust radius, the height and pressure search, the smoothing.
``DesignOptions()`` is the setting that gives the README's Table 1 (with
:func:`~flexmold_jax.machine.default_scene`). Variants that exist only to
reproduce an ablation (other optimisers, the paper's per-vertex update, other
contact models, 6-DOF ICP, p* at a fixed pose) sit apart in :class:`Ablations`
(``DesignOptions.ablation``); ``benchmarks/design_ablation.py`` compares them.
docs/design.md gives the measurements behind each default.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..ranges import check_fields, number
from .weingarten import WeingartenOptions

__all__ = ["DesignOptions", "Ablations", "MachineSearchOptions", "OPTIMIZERS", "CONTACT_MOTIONS", "FOLLOW_MODELS"]

OPTIMIZERS = ("gradient", "gauss-newton", "lbfgs", "adam")
FOLLOW_MODELS = ("rigid", "normal", "hybrid")  # the guesses of parametrization.contact_follow
CONTACT_MOTIONS = FOLLOW_MODELS + ("history",)


def _need(ok, message):
    if not ok:
        raise ValueError(message)


@dataclass(frozen=True)
class Ablations:
    """Design-loop variants kept to reproduce ablations (not recommended; docs/design.md).

    Attributes:
        optimizer: "gradient" (recommended): the paper's smoothed descent (Eq. 16) with
            backtracking; "gauss-newton": Levenberg-Marquardt on the point-to-plane
            residuals in the smoothing metric (drives the frozen-contact model lower but
            over-fits it); "lbfgs" / "adam": optax on the raw gradient (Sec. 5.4.2's
            ablation of the smoothing).
        learning_rate: Adam's step, m per step.
        parametrization: "curve" (recommended): the design DOFs are centerline-node
            displacements; "vertex": the paper's free per-vertex update, curves fitted
            afterwards (needs ``trust_radius = None``).
        curve_smoothing: second-difference weight of that curve fit ("vertex" only).
        contact_motion: how membrane stuck on a board follows a board move:
            "hybrid" (recommended: vertical part carried rigidly, horizontal part along the
            pipe normal), "rigid", "normal", or "history" (the derivative of the
            deflation through its contact history; one recorded deflation per round).
        icp_dofs: "paper" (recommended, 3 DOF: two tilts and the lift) or "full" (6 DOF).
        pressure_pose: "refit" (recommended: each D(p) of the p* search re-fits the pose)
            or "fixed" (the pose held, as in the paper's Eq. 11).
        trust_update: "ratio" (recommended: the trust radius follows the ratio test, see
            ``DesignOptions.trust_radius``) or "fixed" (every kept round keeps the radius, a
            discarded one halves it to half its largest node move).
    """

    optimizer: Literal["gradient", "gauss-newton", "lbfgs", "adam"] = "gradient"
    learning_rate: float = number(2e-4, "(0, 1]", "m")
    parametrization: Literal["curve", "vertex"] = "curve"
    curve_smoothing: float = number(1e-2, "[0, 1e6]")
    contact_motion: Literal["hybrid", "rigid", "normal", "history"] = "hybrid"
    icp_dofs: Literal["paper", "full"] = "paper"
    pressure_pose: Literal["refit", "fixed"] = "refit"
    trust_update: Literal["ratio", "fixed"] = "ratio"

    def __post_init__(self):
        check_fields(self)
        _need(self.optimizer in OPTIMIZERS, f"optimizer must be one of {OPTIMIZERS}, found {self.optimizer!r}")
        _need(self.parametrization in ("curve", "vertex"),
              f"parametrization must be 'curve' or 'vertex', found {self.parametrization!r}")
        _need(self.contact_motion in CONTACT_MOTIONS,
              f"contact_motion must be one of {CONTACT_MOTIONS}, found {self.contact_motion!r}")
        _need(self.contact_motion != "history" or self.parametrization == "curve",
              'contact_motion = "history" needs parametrization = "curve" (it differentiates in the centerline nodes)')
        _need(self.icp_dofs in ("paper", "full"), f"icp_dofs must be 'paper' or 'full', found {self.icp_dofs!r}")
        _need(self.trust_update in ("ratio", "fixed"),
              f"trust_update must be 'ratio' or 'fixed', found {self.trust_update!r}")
        _need(self.pressure_pose in ("refit", "fixed"),
              f"pressure_pose must be 'refit' or 'fixed', found {self.pressure_pose!r}")


@dataclass(frozen=True)
class MachineSearchOptions:
    """The machine search between design rounds (:mod:`~flexmold_jax.design.machine_search`).

    After every round but the last, Gauss-Newton on the machine itself along each board's
    plan offset and turn (the moves the frozen-contact model mispredicts): a Jacobian by
    forward differences of whole deflations, then Levenberg-Marquardt steps with Broyden
    updates in a trust region managed by its ratio test. The next round starts from the
    best design it found.

    Attributes:
        steps: Levenberg-Marquardt steps at most, one deflation each (0: no search).
        fd_step: forward-difference step of each coefficient, m.
        radius: the first trust radius (largest board-end move of a step), m.
        tol: end when a step lowers D by less than this share.
        workers: deflations run side by side (the Jacobian's 2 b columns).
    """

    steps: int = number(0, "[0, 1000]", integer=True)
    fd_step: float = number(1e-3, "(0, 0.05)", "m")
    radius: float = number(2e-3, "(0, 0.05)", "m")
    tol: float = number(1e-3, "[0, 1)")
    workers: int = number(2, "[1, 16]", integer=True)

    def __post_init__(self):
        check_fields(self)


@dataclass(frozen=True)
class DesignOptions:
    """Options of :func:`~flexmold_jax.design.design_mold` (validated on construction).

    The defaults are the recommended settings (Table 1 in the README).

    Attributes:
        rounds: design rounds. Each round runs local-global steps on the frozen-contact
            model, extracts the curves and re-simulates the machine from scratch (the
            verification); the next round starts from that machine state. Five: each round
            costs a deflation (10-15 s on the default mesh), and rounds three to five bring
            the four reachable targets from 0.019-0.032 mm MAE to 0.016-0.022 mm and their
            largest error from 0.20-0.83 mm to 0.13-0.46 mm (docs/design.md, "Targets the
            machine made").
        max_steps: local-global steps per round at most.
        trust_radius: how far, m, a centerline node may move in the first round (None or 0:
            no limit). Later rounds' radii follow the ratio test of the machine's verified
            decrease of D against the model's prediction: a round that verifies no better than
            the best so far is discarded and the next restarts from the best round with a
            quarter of the discarded round's largest node move; a kept round whose ratio is
            above 3/4 and whose move reached the radius doubles it (the machine as the truth).
        final_trust_radius: the last round's radius when smaller, m (None: no change).
        max_restarts: stop after this many discarded rounds in a row (None or 0: never).
        round_tol: stop when a round gains less than this share of the best MAE (None: never).
        keep_best: return the round that verified best (else the last).
        rel_tol: end a round when a step lowers D by less than this share.
        step_length: the first step moves the design vertices by at most this, m.
        max_halvings: backtracking halvings of a step before the round ends.
        objective_power: the exponent q of the objective sum_i w_i |e_i|^q that the rounds
            lower (2: Eq. 13's least squares). A larger q weighs the largest errors, which sit
            at the panel's edges and corners, more; each round's start reweights Eq. 13 from
            the machine state it starts from (one iteratively reweighted least-squares step).
        smoothing: smoothing length of Eq. 16 in mean edge lengths (lambda_s = ell^2 with
            the metric graph Laplacian); 0: none.
        curve_directions: the directions a centerline node may move: "plane" (both
            normal to the centerline), "normal" (the mean pipe normal of its contact
            band) or "in_plane" (normal to the centerline within the board's best-fit
            plane: flat CNC-cut boards stay flat).
        h0: the boards' height: "search" (start at Eq. 7 clipped to ``max_h0``, then move
            the boards by ``h0_step`` while p* sits on a bound of ``p_bounds``, within
            ``h0_range``; each height costs one deflation), "eq7" (Eq. 7 clipped), or a
            centroid height in m.
        max_h0: highest centroid height Eq. 7 may give, m.
        h0_step: height change per try of the search, m.
        h0_range: (lowest, highest) centroid height the search may try, m.
        icp: fit the panel pose (the local step).
        target_samples: target points per side of the panel's parameter grid (D, Eq. 13).
        optimize_pressure: find p* (Eq. 11); False keeps the scene's pressure.
        pressure_each_round: search p* again at the start of every round.
        p_bounds: admissible p*, Pa (the machine's working range, paper Sec. 6).
        p_tol: stop the p* search when the pressure update is below this, Pa.
        interior: solve the interior sub-problem inside the contact ring (False: the
            whole membrane).
        reuse_factor: carry one Cholesky factor across the loop's solves (chord steps
            from the exact Hessian of the last gradient; each solve still stops at the
            scene's tolerance).
        verify: re-simulate from scratch with the extracted curves.
        curve_samples: points per initial support polyline.
        weingarten: options of the Weingarten fit and of the initial supports.
        search: the machine search between rounds (:class:`MachineSearchOptions`).
        ablation: variants kept for ablations (:class:`Ablations`).
        progress: tqdm bars.
    """

    rounds: int = number(5, "[1, 1000]", integer=True)
    max_steps: int = number(15, "[0, 100000]", integer=True)
    trust_radius: float | None = number(0.001, "[0, 1]", "m", optional=True)
    final_trust_radius: float | None = number(None, "[0, 1]", "m")
    max_restarts: int | None = number(2, "[0, 1000]", integer=True, optional=True)
    round_tol: float | None = number(None, "[0, 1)")
    keep_best: bool = True
    rel_tol: float = number(1e-3, "[0, 1]")
    step_length: float = number(1e-3, "(0, 1]", "m")
    max_halvings: int = number(6, "[0, 100]", integer=True)
    objective_power: float = number(2.0, "[2, 16]")
    smoothing: float = number(3.0, "[0, 1000]")
    curve_directions: Literal["plane", "normal", "in_plane"] = "plane"
    h0: Literal["search", "eq7"] | float = number("search", "[-5, 5]", "m", words=("search", "eq7"))
    max_h0: float = number(0.05, "(0, 5]", "m")
    h0_step: float = number(0.025, "(0, 1]", "m")
    h0_range: tuple[float, float] = number((-0.1, 0.125), "[-5, 5]", "m")
    icp: bool = True
    target_samples: int = number(41, "[3, 201]", integer=True)
    optimize_pressure: bool = True
    pressure_each_round: bool = True
    p_bounds: tuple[float, float] = number((-2000.0, -600.0), "[-1e5, 0)", "Pa")
    p_tol: float = number(0.5, "(0, 1e4]", "Pa")
    interior: bool = True
    reuse_factor: bool = True
    verify: bool = True
    curve_samples: int = number(33, "[3, 257]", integer=True)
    weingarten: WeingartenOptions = field(default_factory=WeingartenOptions)
    search: MachineSearchOptions = field(default_factory=MachineSearchOptions)
    ablation: Ablations = field(default_factory=Ablations)
    progress: bool = False

    def __post_init__(self):
        _need(isinstance(self.ablation, Ablations), f"ablation must be an Ablations, found {type(self.ablation).__name__}")
        _need(isinstance(self.search, MachineSearchOptions),
              f"search must be a MachineSearchOptions, found {type(self.search).__name__}")
        _need(isinstance(self.weingarten, WeingartenOptions),
              f"weingarten must be a WeingartenOptions, found {type(self.weingarten).__name__}")
        check_fields(self)
        set_ = lambda name, v: object.__setattr__(self, name, v)
        for name in ("trust_radius", "final_trust_radius", "max_restarts"):  # TOML has no null: 0 is none
            if getattr(self, name) == 0:
                set_(name, None)
        _need(self.curve_directions in ("normal", "plane", "in_plane"),
              f"curve_directions must be 'normal', 'plane' or 'in_plane', found {self.curve_directions!r}")
        _need(self.trust_radius is None or self.ablation.parametrization == "curve",
              "trust_radius needs the curve parametrization (it bounds the centerline nodes): "
              "set trust_radius = None with ablation.parametrization = 'vertex'")
        _need(self.final_trust_radius is None or (self.trust_radius is not None and self.rounds >= 2),
              f"final_trust_radius needs a trust_radius and rounds >= 2, found {self.final_trust_radius!r}")
        _need(self.h0 != "search" or self.optimize_pressure,
              "h0 = 'search' moves the boards while p* sits on a bound of p_bounds: it needs optimize_pressure = true "
              "(or set h0 = 'eq7' or a height)")
        _need(len(self.h0_range) == 2 and self.h0_range[0] < self.h0_range[1],
              f"h0_range must be (lowest, highest) heights in m, found {self.h0_range}")
        _need(isinstance(self.pressure_each_round, bool),
              f"pressure_each_round must be true or false, found {self.pressure_each_round!r}")
        _need(len(self.p_bounds) == 2 and self.p_bounds[0] < self.p_bounds[1],
              f"p_bounds must be (lowest, highest) suction pressures in Pa, found {self.p_bounds}")
