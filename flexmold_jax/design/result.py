"""What a design returns: :class:`DesignResult`, and :class:`RoundOutcome` per verified round."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..machine.deflate import DeflationResult
from ..machine.scene import MachineScene
from .pressure import Target
from .supports import InitialSupports
from .weingarten import WeingartenFit

__all__ = ["DesignResult", "RoundOutcome"]


@dataclass(frozen=True)
class RoundOutcome:
    """One design round as the design may return it.

    Attributes:
        round: its index (0-based).
        curves: four (m, 3) support centerlines, machine coordinates, m.
        p: its pressure p*, Pa.
        target: the target at the round's design pose.
        scene: the machine with the round's curves.
        x: (n, 3) its optimised membrane (frozen-contact model), m.
        metrics: Table-1 metrics so far ("initial", "optimized", "verification", ...).
        verification: the re-simulation from scratch, or None.
        verification_pose: (R, t) re-fitted by ICP to the re-simulated membrane, or None.
        mae: the verification's MAE, mm (NaN without one).
    """

    round: int
    curves: list
    p: float
    target: Target
    scene: MachineScene
    x: np.ndarray
    metrics: dict
    verification: DeflationResult | None
    verification_pose: tuple | None
    mae: float = float("nan")


@dataclass(frozen=True)
class DesignResult:
    """Result of :func:`~flexmold_jax.design.design_mold`.

    Attributes:
        curves: four (m, 3) support centerlines, machine coordinates, m.
        p_star: the optimal pressure, Pa.
        R, t: panel pose (machine = R y + t), t in m.
        scene: the machine scene with the extracted curves (ready for :func:`~flexmold_jax.machine.deflate`).
        membrane: (n, 3) optimised membrane (interior relaxed at p*), m.
        metrics: Table-1 metrics (:func:`~flexmold_jax.design.metrics.table1_metrics`)
            for "initial" (Weingarten start at p*), "optimized" and, with
            verification, "verification" (re-simulated, pose re-fitted by ICP)
            and "verification_fixed_pose" (the design's pose).
        history: per step: D (m^2), boundary MAE (mm), eta, halvings, pose, seconds.
        snapshots: membrane positions (n, 3) after each step (step 0: the start).
        timings: seconds per phase.
        init: the :class:`InitialSupports`; fit: the :class:`WeingartenFit` (None
            from :func:`~flexmold_jax.design.optimize_supports`).
        verification: the re-simulation's :class:`DeflationResult`, or None.
        target: the :class:`Target` (panel frame points and the final pose).
        h0: centroid height of the initial curves, m (with ``h0 = "search"`` the one chosen);
            h0_eq7: what Eq. 7 gave, m (NaN without a Weingarten initialisation).
        rounds: per design round, its "optimized" and "verification" metrics; with a
            trust radius also "trust_radius_m" and "moved_m" (the largest node move), m;
            "boards_outside_bands": the boards that left the mesh's fine bands (a warning too);
            "ratio": the verified decrease of D over the one the model predicted (the trust
            radius's ratio test); "machine_search": the search that followed the round
            (its status, deflations, D before and after, steps, the best design's metrics).
        verification_pose: (R, t) re-fitted by ICP to the re-simulated membrane, or None.
        chosen_round: the round returned (0-based; with ``keep_best`` the one that
            verified best, else the last).
        h0_search: with ``h0 = "search"``, per height tried: its lift above the start
            ("lift_m", m), "p_star_pa", "D" (m^2), "mae_mm" at p* and the fitted pose,
            "chosen"; or "error" where its deflation failed.
    """

    curves: list
    p_star: float
    R: np.ndarray
    t: np.ndarray
    scene: MachineScene
    membrane: np.ndarray
    metrics: dict
    history: tuple
    snapshots: tuple
    timings: dict
    init: InitialSupports | None
    fit: WeingartenFit | None
    verification: DeflationResult | None
    target: Target
    h0: float
    h0_eq7: float
    rounds: tuple = ()
    verification_pose: tuple | None = None
    chosen_round: int = 0
    h0_search: tuple = ()
