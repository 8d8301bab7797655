"""Inverse design of the mold: the local-global loop (paper Sec. 5.4) and its verification.

:func:`design_mold` turns a target panel into support centerlines, an optimal
pressure p* and a panel pose:

1. Weingarten initialisation (Sec. 4.2): fit, four section-plane supports, h0,
   bounding-box rotation and initial pose (:func:`initial_design`).
2. Forward simulation: inflate, deflate onto the supports (step-and-project
   contact), find p* (Eq. 11) on the interior sub-problem, and deflate again
   from scratch to p* so that the contact set is the one the machine makes.
3. Local-global loop, until D stops decreasing (relative ``rel_tol``) or
   ``max_steps``:

   * local: point-to-plane ICP of the pose, 3 DOF (tilts about x and z, lift
     along y; Eq. 13);
   * global: dD/dx_d for the design (contact) vertices by one adjoint solve of
     the interior sub-problem (Eq. 14-15, implicit differentiation), smoothed by
     ``(I + lambda_s L)^-1`` over the design-vertex graph (Eq. 16), a step
     ``eta`` with backtracking on D;
   * relax: re-solve the interior at p* with the pose held.

4. Finalise: each centerline is re-fitted as the original centerline plus a
   smooth displacement implied by its design vertices (:mod:`.curves`), the
   machine is re-run from scratch with the new pipes (flat membrane, inflate,
   deflate to p*) and the result is evaluated again. The verification is
   reported beside the optimised result, always.

Choices where the paper is silent or ambiguous (each an option):

* ``h0``: Eq. 7 uses rho = lambda/mu. On the four test panels the fitted
  lambda/mu is below half the membrane span, where Eq. 7 has no real value and
  the curves would sit d/2 = 0.33 m above the clamp, out of the machine's
  reach. The default keeps Eq. 7 but clips h0 to ``max_h0`` (0.05 m), and the
  clipping is reported; a number fixes h0. ``"search"`` starts there and moves
  the boards by ``h0_step`` while p* sits at a bound of the machine's pressure
  range (:func:`optimize_supports`): height and pressure both set how far the
  membrane sags between the boards, and the machine's pressure range is narrow.
* ``lambda_s`` (Eq. 16): the paper sets it to "the mean edge length" with an
  unstated Laplacian. Here L is the metric graph Laplacian of the design
  vertices (edge weights 1/|e|^2, units 1/m^2) and ``lambda_s = ell^2`` with the
  smoothing length ``ell = smoothing * mean edge`` (default 3): a design
  wave of length w is damped by 1 / (1 + ell^2 (2 pi / w)^2). With the
  combinatorial Laplacian this is lambda = smoothing^2 = 9 graph units, the
  paper's "mean edge length" read in millimetres on its ~10 mm meshes.
* The interior sub-problem holds the vertices outside the contact ring fixed;
  the verification re-simulation measures what that costs.
"""
from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ..machine.deflate import DeflationResult, deflate, panel_load
from ..machine.history import support_tangent
from ..machine.interior import interior_problem, solve_interior
from ..machine.pressure import Target, objective_at, secant_minimize
from ..machine.scene import MachineScene, Support
from ..solve.equilibrium import solve_equilibrium
from ..solve.newton import FactorReuse
from ..solve.solution import Solution, Status
from ..solve.sensitivity import sensitivity_matrix
from .curves import arc_parameter, extract_curve
from .icp import icp_pose
from .metrics import table1_metrics
from .objective import closest_points, point_to_plane
from .smoothing import design_graph, mean_edge_length, ring_laplacian, smoothing_operator
from .supports import InitialSupports, _centroid, initial_supports
from .weingarten import WeingartenFit, WeingartenOptions, weingarten_fit

__all__ = ["DesignOptions", "MoldDesign", "design_mold", "initial_design", "optimize_supports"]


FOLLOW_MODELS = ("rigid", "normal", "hybrid")  # the contact_motion guesses of contact_follow
CONTACT_MOTIONS = FOLLOW_MODELS + ("history",)  # DesignOptions.contact_motion


@dataclass(frozen=True)
class DesignOptions:
    """Options of :func:`design_mold` (validated on construction).

    Attributes:
        max_steps: local-global iterations per round at most.
        rounds: design rounds; each ends with the verification re-simulation, and
            the next round starts from that re-simulated machine state (with a
            ``trust_radius``: from the best round's, when this one verified worse).
        keep_best: return the round whose re-simulation (verification MAE) is best,
            not simply the last one (with ``verify``; every round stays in ``rounds``).
        optimizer: "gradient" (default): the paper's smoothed gradient descent
            (Eq. 16) with backtracking; "gauss-newton": Levenberg-Marquardt on the
            point-to-plane residuals, Jacobian from the sensitivity matrix (Eq. 15),
            damped in the smoothing metric I + lambda_s L. Gauss-Newton drives the
            frozen-contact model far lower (TP1: 0.022 mm MAE) but over-fits it:
            its re-simulation verified at 0.34 mm, against 0.10 mm for the smoothed
            descent, which moves only along well-determined directions; "lbfgs" / "adam": optax on
            the raw gradient (the ablation of Sec. 5.4.2's smoothing; set
            ``smoothing = 0`` and ``parametrization = "vertex"`` for the paper's
            setting without it).
        learning_rate: Adam's step size, m per step (its first step moves each DOF by
            lr |g| / (|g| + eps), at most lr). L-BFGS does not use it: its first step
            is the raw gradient (optax shortens it only where its norm exceeds 1),
            later ones its quasi-Newton direction, each backtracked on D.
        parametrization: "curve" (default): the design DOFs are displacements of
            the centerline nodes, and each design vertex moves with its pipe's
            cross-section (what moving a board does to membrane stuck on it);
            "vertex": the paper's free per-vertex update of Eq. 16, curves fitted
            afterwards (:func:`~flexmold_jax.design.curves.extract_curve`).
        contact_motion: how the membrane stuck on a board follows a design change.
            "rigid" (default): each design vertex moves with its pipe's cross-section
            (the material points translate with the board); "normal": it moves only
            along its own pipe normal, by the normal component of its board's
            displacement, so it stays on the moved pipe without sliding over it;
            "hybrid": the vertical part of the board's displacement is carried
            rigidly, the horizontal part as "normal"; "history" (curve
            parametrization only): as the derivative of the deflation through its
            contact history says (:func:`~flexmold_jax.machine.history.support_tangent`,
            exact for board moves that stick the same vertices in the same load
            steps), which costs a recorded deflation at p* before the first round
            and one tangent pass per round. The first three are guesses; none predicts the machine well
            (``benchmarks/contact_motion.py``, docs/design.md): on the default scene a
            board moved 1 mm outward lowers the panel by 0.27 mm in a full
            re-deflation, where "rigid" predicts +0.44 mm and "normal" and "hybrid"
            -0.11 mm; a board raised 1 mm lifts it by 0.29 mm, where "rigid" and
            "hybrid" predict 0.27 mm and "normal" 0.24 mm.
        curve_directions: in curve mode, "plane" (default): both directions normal
            to the centerline; "normal": only the mean pipe normal of each node's
            contact band (toward the membrane), one DOF per node. On the reachable
            test target, "normal" verified worse (0.54 vs 0.31 mm at fixed pose);
            "in_plane": only the direction normal to the centerline within its board's
            (best-fit) plane, one DOF per node, and the two planes' common line at a
            corner node two boards share. The machine's boards are flat CNC-cut MDF
            (paper Sec. 6.1), so a centerline must stay in its board's plane: "plane"
            bends boards out of their planes, "in_plane" keeps planar boards planar and
            where they stand, and changes only the shape of their top edges.
        trust_radius: how far, m, any centerline node may move from where its round
            started (None: no limit; curve mode). The frozen-contact model is trusted
            only this far. A round whose re-simulation verifies no better than the best
            round so far (by more than 1e-6 mm) is discarded: the next round restarts
            from the best round's machine state with the radius set to half the largest
            node move of the discarded round (a trust-region method, the machine as the
            truth; halving the radius alone would repeat the discarded round exactly when
            the radius did not bind it).
        final_trust_radius: the radius of the last round (``rounds - 1``), m, when smaller
            than the one it would have (None: no change). The frozen-contact model's lag
            (verified minus optimised MAE) grows with the step: on TP2 its 2 mm rounds lag
            by 0.09-0.14 mm, a last round of 1 mm by 0.091 mm (docs/design.md). A short last round
            returns a design whose optimised figure the re-simulation confirms.
        max_restarts: with a ``trust_radius``, stop after this many restarts in a row
            (rounds that verified no better than the best); None: run all ``rounds``. Below
            the machine's own noise floor smaller radii only spend deflations (the
            reachable test target: 0.10 and 0.15 mm after the best 0.046 mm).
        round_tol: stop the rounds when one verifies better than the best before it by
            less than this share of that best MAE (None: run all ``rounds``). Each round
            costs a deflation; on TP1 the rounds after the second gain under 1% each.
        rel_tol: stop when a step lowers D by less than this share.
        step_length: the first global step moves the design vertices by at most this, m.
        max_halvings: backtracking halvings of a step before the loop stops.
        smoothing: smoothing length ell in mean edge lengths (lambda_s = ell^2, metric L); 0: none.
        h0: "eq7" (Eq. 7 clipped to ``max_h0``), a height in m for the curves' centroid, or
            "search": start as "eq7", then raise the boards (and the panel) by ``h0_step``
            while p* sits at the upper bound of ``p_bounds`` (the panel wants less suction
            than the machine gives), lower them while it sits at the lower bound; stop when
            p* lies inside the range, D (at p* and the fitted pose) stops falling, or the
            next height leaves ``h0_range``. Each height tried costs one deflation.
        max_h0: highest centroid height Eq. 7 may give, m.
        h0_step: height change per try of the "search", m.
        h0_range: (lowest, highest) centroid height the "search" may try, m: the boards'
            travel, which the paper does not give. Its Sec. 4.1 has the frames "below the
            rest state of the membrane" (h0 < 0), its Sec. 4.2 (Eq. 7) above it; the default
            allows both, 100 mm below the clamp plane to 125 mm above.
        icp: run the local (pose) step; icp_dofs: "paper" (3 DOF) or "full" (6 DOF).
        target_samples: target points per side of the panel's parameter grid.
        optimize_pressure: find p* (Eq. 11); False keeps ``scene.pressure``.
        pressure_pose: "refit" (default): every evaluation of D(p) in the p* search
            first re-fits the pose by ICP (with ``icp``), so p* minimises D over
            pressure and pose together; "fixed": the pose held, as in the paper's
            Eq. 11. With the pose held, p* stays near the pressure the pose was fitted
            at (a lift of the panel trades against a change of p; docs/design.md).
        pressure_each_round: search p* again at the start of every round (from that
            round's re-simulated machine state); False: only in the first.
        p_bounds: admissible p*, Pa. Default: the machine's working range (paper,
            Sec. 6: "the applied pressure range (-600 Pa to -2000 Pa)").
        p_tol: stop the p* search when the pressure update is below this, Pa.
        interior: use the interior sub-problem (False: the full membrane).
        reuse_factor: carry one Cholesky factor across the loop's solves (chord steps,
            :class:`~flexmold_jax.solve.FactorReuse`), starting each relaxation from the
            exact Hessian that the last gradient factored (``EquilibriumContext.carry``).
            Each relaxation still stops at the scene's tolerance: the equilibria agree to
            4e-14 m on TP3 and 1e-13 m on TP4. After the first, TP3's full-membrane
            relaxations take 5-8 chord steps and no factorisation, against 4-6 Newton steps
            each factored (docs/design.md). Off by default: the coarse unbanded mesh of the
            CI reachable design turns those 1e-13 m into another design (verified at 0.131 mm
            against 0.051 mm), as a 1e-16 m change of the contact distances did
            (docs/machine.md); the Table-1 configs turn it on.
        curve_smoothing: second-difference weight of the curve extraction.
        verify: re-simulate from scratch with the extracted curves.
        plane_offset: section planes outside the panel boundary, m.
        curve_samples: points per initial support polyline.
        weingarten: options of the Weingarten fit.
        progress: tqdm bars.
    """

    max_steps: int = 40
    rounds: int = 2
    keep_best: bool = True
    optimizer: str = "gradient"
    learning_rate: float = 2e-4
    parametrization: str = "curve"
    contact_motion: str = "rigid"
    curve_directions: str = "plane"
    trust_radius: float | None = None
    final_trust_radius: float | None = None
    max_restarts: int | None = 2
    round_tol: float | None = None
    rel_tol: float = 1e-3
    step_length: float = 1e-3
    max_halvings: int = 6
    smoothing: float = 3.0
    h0: object = "eq7"
    max_h0: float = 0.05
    h0_step: float = 0.025
    h0_range: tuple = (-0.1, 0.125)
    icp: bool = True
    icp_dofs: str = "paper"
    target_samples: int = 41
    optimize_pressure: bool = True
    pressure_pose: str = "refit"
    pressure_each_round: bool = True
    p_bounds: tuple = (-2000.0, -600.0)
    p_tol: float = 0.5
    interior: bool = True
    reuse_factor: bool = False
    curve_smoothing: float = 1e-2
    verify: bool = True
    plane_offset: float = 0.02
    curve_samples: int = 33
    weingarten: WeingartenOptions = field(default_factory=WeingartenOptions)
    progress: bool = False

    def __post_init__(self):
        def need(ok, msg):
            if not ok:
                raise ValueError(msg)
        need(int(self.max_steps) >= 0 and int(self.max_halvings) >= 0, "max_steps and max_halvings must be >= 0")
        need(int(self.rounds) >= 1, f"rounds must be >= 1, found {self.rounds}")
        need(self.optimizer in ("gauss-newton", "gradient", "lbfgs", "adam"),
             f"optimizer must be 'gauss-newton', 'gradient', 'lbfgs' or 'adam', found {self.optimizer!r}")
        need(self.learning_rate > 0, f"learning_rate must be positive, found {self.learning_rate}")
        need(self.contact_motion in CONTACT_MOTIONS,
             f"contact_motion must be one of {CONTACT_MOTIONS}, found {self.contact_motion!r}")
        need(self.contact_motion != "history" or self.parametrization == "curve",
             'contact_motion = "history" needs parametrization = "curve" (it differentiates in the centerline nodes)')
        need(self.curve_directions in ("normal", "plane", "in_plane"),
             f"curve_directions must be 'normal', 'plane' or 'in_plane', found {self.curve_directions!r}")
        need(self.parametrization in ("curve", "vertex"),
             f"parametrization must be 'curve' or 'vertex', found {self.parametrization!r}")
        need(self.rel_tol >= 0 and self.step_length > 0, "rel_tol >= 0 and step_length > 0 required")
        need(self.trust_radius is None or (isinstance(self.trust_radius, (int, float)) and self.trust_radius > 0),
             f"trust_radius must be None or a positive length in m, found {self.trust_radius!r}")
        need(self.trust_radius is None or self.parametrization == "curve",
             "trust_radius needs parametrization = 'curve' (it bounds the centerline nodes)")
        need(self.final_trust_radius is None or (self.trust_radius is not None
                                                 and isinstance(self.final_trust_radius, (int, float))
                                                 and self.final_trust_radius > 0 and int(self.rounds) >= 2),
             f"final_trust_radius must be None or a positive length in m (with a trust_radius and rounds >= 2), "
             f"found {self.final_trust_radius!r}")
        need(self.max_restarts is None or (type(self.max_restarts) is int and self.max_restarts >= 1),
             f"max_restarts must be None or an integer >= 1, found {self.max_restarts!r}")
        need(self.round_tol is None or (isinstance(self.round_tol, (int, float)) and not isinstance(self.round_tol, bool)
                                        and 0 <= self.round_tol < 1),
             f"round_tol must be None or a share in [0, 1), found {self.round_tol!r}")
        need(self.smoothing >= 0 and self.curve_smoothing >= 0, "smoothing and curve_smoothing must be >= 0")
        need(self.h0 in ("eq7", "search") or (isinstance(self.h0, (int, float)) and not isinstance(self.h0, bool)
                                               and np.isfinite(self.h0)),
             f"h0 must be 'eq7', 'search' or a height in m, found {self.h0!r}")
        need(self.max_h0 > 0, f"max_h0 must be positive, found {self.max_h0}")
        need(self.h0_step > 0, f"h0_step must be a positive length in m, found {self.h0_step}")
        need(self.h0 != "search" or self.optimize_pressure,
             "h0 = 'search' moves the boards while p* sits on a bound of p_bounds: it needs optimize_pressure = true")
        need(len(self.h0_range) == 2 and self.h0_range[0] < self.h0_range[1],
             f"h0_range must be (lowest, highest) heights in m, found {self.h0_range}")
        need(self.icp_dofs in ("paper", "full"), f"icp_dofs must be 'paper' or 'full', found {self.icp_dofs!r}")
        need(self.pressure_pose in ("refit", "fixed"),
             f"pressure_pose must be 'refit' or 'fixed', found {self.pressure_pose!r}")
        need(isinstance(self.pressure_each_round, bool),
             f"pressure_each_round must be true or false, found {self.pressure_each_round!r}")
        need(int(self.target_samples) >= 3 and int(self.curve_samples) >= 3, "target_samples, curve_samples >= 3")
        lo, hi = self.p_bounds
        need(lo < hi < 0, f"p_bounds must be increasing suction pressures (< 0), found {self.p_bounds}")
        need(self.p_tol > 0 and self.plane_offset >= 0, "p_tol > 0 and plane_offset >= 0 required")


@dataclass(frozen=True)
class MoldDesign:
    """Result of :func:`design_mold`.

    Attributes:
        curves: four (m, 3) support centerlines, machine coordinates, m.
        p_star: the optimal pressure, Pa.
        R, t: panel pose (machine = R y + t), t in m.
        scene: the machine scene with the extracted curves (ready for :func:`deflate`).
        membrane: (n, 3) optimised membrane (interior relaxed at p*), m.
        metrics: Table-1 metrics (:func:`~flexmold_jax.design.metrics.table1_metrics`)
            for "initial" (Weingarten start at p*), "optimized" and, with
            verification, "verification" (re-simulated, pose re-fitted by ICP)
            and "verification_fixed_pose" (the design's pose).
        history: per step: D (m^2), boundary MAE (mm), eta, halvings, pose, seconds.
        snapshots: membrane positions (n, 3) after each step (step 0: the start).
        timings: seconds per phase.
        init: the :class:`InitialSupports`; fit: the :class:`WeingartenFit` (None
            from :func:`optimize_supports`).
        verification: the re-simulation's :class:`DeflationResult`, or None.
        target: the :class:`Target` (panel frame points and the final pose).
        h0: centroid height of the initial curves, m (with ``h0 = "search"`` the one chosen);
            h0_eq7: what Eq. 7 gave, m (NaN without a Weingarten initialisation).
        rounds: per design round, its "optimized" and "verification" metrics; with a
            trust radius also "trust_radius_m" and "moved_m" (the largest node move), m;
            "boards_outside_bands": the boards that left the mesh's fine bands (a warning too).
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


def _supports(curves, radius) -> tuple[Support, ...]:
    return tuple(Support(tuple(map(tuple, np.asarray(c, dtype=float).tolist())), radius) for c in curves)


def initial_design(panel, scene: MachineScene, options: DesignOptions | None = None):
    """Weingarten initialisation in machine coordinates.

    Returns (scene with the initial supports, :class:`InitialSupports` (with the h0
    used), :class:`WeingartenFit`, the h0 of Eq. 7 before clipping, m).
    """
    opts = options or DesignOptions()
    fit = weingarten_fit(panel, opts.weingarten)
    radius = scene.supports[0].radius
    R_c = scene.contact_radius(0)
    init = initial_supports(fit, panel, membrane_size=(scene.membrane.width, scene.membrane.depth),
                            contact_radius=R_c, plane_offset=opts.plane_offset, samples=opts.curve_samples)
    h0_eq7 = init.h0
    h0 = min(h0_eq7, opts.max_h0) if opts.h0 in ("eq7", "search") else float(opts.h0)
    lift = np.array([0.0, h0 - h0_eq7, 0.0])
    init = dataclasses.replace(init, curves=[c + lift for c in init.curves], t=init.t + lift, h0=h0)
    posed = Target.from_panel(panel, init.R, init.t, samples=9).posed
    half = np.max(np.abs(posed[:, [0, 2]]), axis=0)
    supports = _supports(init.curves, radius)
    scene = dataclasses.replace(scene, supports=supports, membrane=scene.membrane.with_bands(supports),
                                panel_half_size=(float(half[0]), float(half[1])))
    return scene, init, fit, h0_eq7


def contact_follow(normals, model: str) -> np.ndarray:
    """(k, 3, 3) maps from a board's displacement to the displacement of each of k stuck vertices.

    Args:
        normals: (k, 3) unit pipe normals at the vertices.
        model: ``DesignOptions.contact_motion``: "rigid" (identity), "normal" (n n^T) or
            "hybrid" (e_y e_y^T + n n^T (I - e_y e_y^T): the vertical part is carried, the
            horizontal part moves the vertex along its normal only).
    """
    if model not in FOLLOW_MODELS:
        raise ValueError(f"contact_motion models of contact_follow are {FOLLOW_MODELS}, found {model!r}")
    n = np.asarray(normals, dtype=float)
    if model == "rigid":
        return np.broadcast_to(np.eye(3), (n.shape[0], 3, 3)).copy()
    P = np.einsum("ni,nj->nij", n, n)
    if model == "hybrid":
        P[:, :, 1] = 0.0
        P[:, 1, 1] += 1.0
    return P


def _curve_nodes(curves, tol=1e-9):
    """Merge the curves' nodes (coincident corner ends become one node).

    Returns (nodes (N, 3), per-curve global node ids, chain edges (E, 2))."""
    nodes, ids, edges = [], [], []
    for c in curves:
        idx = []
        for q in np.asarray(c, dtype=float):
            hit = [k for k, r in enumerate(nodes) if np.linalg.norm(r - q) < tol] if len(idx) in (0, len(c) - 1) else []
            if hit:
                idx.append(hit[0])
            else:
                nodes.append(q)
                idx.append(len(nodes) - 1)
        ids.append(np.asarray(idx))
        edges += list(zip(idx[:-1], idx[1:]))
    return np.asarray(nodes), ids, np.asarray(edges)


class _Loop:
    """Host-side state of the local-global loop on one deflated membrane.

    ``x, pinned, curve, p``: the deflated state the round starts from (contact
    set, pipe normals and foot points are taken from it). ``radius``: the trust
    radius of the centerline nodes around the scene's own, m (None: no limit).
    ``tangent``: for ``contact_motion = "history"``, that deflation's
    :func:`~flexmold_jax.machine.history.support_tangent` (n, 3, 3 N_nodes).
    """

    def __init__(self, scene: MachineScene, x, pinned, curve, p, target: Target, opts: DesignOptions,
                 radius=None, tangent=None):
        self.scene, self.opts, self.radius = scene, opts, radius
        self.mesh, self.F = scene.mesh, scene.mesh.F
        self.mat = scene.material_model
        self.load = panel_load(scene)
        self.x = np.array(x, dtype=float)
        self.p = float(p)
        self.pinned = np.asarray(pinned).copy()
        self.curve = np.asarray(curve).copy()
        self.design = self.curve >= 0
        self.target = target
        self.sub = None
        if opts.interior:
            try:
                self.sub = interior_problem(self.mesh, self.pinned, target.posed[:, [0, 2]].mean(axis=0),
                                            scene.bending)
            except ValueError:
                pass  # the ring is not closed: fall back to the full membrane
        self.sub_mesh = self.mesh if self.sub is None else self.sub.mesh
        self.sub_pinned = self.pinned if self.sub is None else ~self.sub.free
        self.reuse = FactorReuse() if opts.reuse_factor else None  # one factor for the loop's solves
        # pipe normals and foot points of the design vertices on their curves
        curves = [s.array for s in scene.supports]
        self.normals = np.zeros((self.mesh.n_vertices, 3))
        self.arc = np.zeros(self.mesh.n_vertices)
        for i, c in enumerate(curves):
            v = np.nonzero(self.curve == i)[0]
            if v.size:
                self.arc[v], foot = arc_parameter(c, self.x[v])
                d = self.x[v] - foot
                self.normals[v] = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.dof_index = np.nonzero(self.design)[0]
        if self.dof_index.size == 0:
            raise ValueError("the deflated membrane touches no support, so there is nothing to design: the boards "
                             "stand too low for this pressure (raise h0), or the membrane passed through the pipes "
                             "in one load step (lower schedule.step)")
        h = mean_edge_length(self.mesh.V_rest, self.mesh.edges)
        lam = (opts.smoothing * h) ** 2
        if opts.parametrization == "curve":
            # design DOFs: displacements of the curves' nodes; each design vertex moves
            # with its pipe's cross-section (piecewise-linear in arc length)
            self.nodes, self.node_ids, chain = _curve_nodes(curves)
            self.nodes0 = self.nodes.copy()
            self.A = _interpolation(curves, self.node_ids, self.curve[self.dof_index], self.arc[self.dof_index],
                                    self.nodes.shape[0])
            L = ring_laplacian(chain, self.nodes.shape[0], X=self.nodes, units="metric")
            # a board slid along its own tangent is the same pipe: only directions
            # normal to the centerline are design directions ("plane"), or only the
            # mean pipe normal at the contact band ("normal": toward the membrane)
            self.basis = _normal_bases(self.nodes, chain)
            if opts.curve_directions == "normal":
                n = np.asarray(self.A.T @ self.normals[self.dof_index])
                n = np.einsum("nij,nkj,nk->ni", self.basis, self.basis, n)  # normal to the tangent
                fallback = self.basis[:, :, 0]  # nodes no vertex touches: the upward normal direction
                ok = np.linalg.norm(n, axis=1) > 1e-12
                n[~ok] = fallback[~ok]
                self.basis = (n / np.linalg.norm(n, axis=1, keepdims=True))[:, :, None]
            elif opts.curve_directions == "in_plane":
                self.basis = _in_plane_bases(curves, self.nodes, self.node_ids, self.basis)
        else:  # the paper's: every design vertex is a DOF
            edges, _ = design_graph(self.mesh.edges, self.design)
            self.A = sp.identity(self.dof_index.size, format="csr")
            self.basis = None
            L = ring_laplacian(edges, self.dof_index.size, X=self.x[self.dof_index], units="metric")
        self.lam_s = lam
        # design DOFs -> design vertex displacements: the interpolation A per axis, then the
        # 3 x 3 map of contact_motion per vertex
        if opts.contact_motion == "history" and tangent is None:
            self.B = None  # a loop for ICP and p* only (its start is no recorded deflation): no steps
        elif opts.contact_motion == "history":
            # the tangent's columns are the supports' own nodes; corner ends merged here are summed
            cols = np.concatenate(self.node_ids)
            P = sp.kron(sp.csr_matrix((np.ones(cols.size), (np.arange(cols.size), cols)),
                                      shape=(cols.size, self.nodes.shape[0])), sp.identity(3))
            self.B = np.asarray(P.T @ tangent[self.dof_index].reshape(-1, 3 * cols.size).T).T
        else:
            follow = sp.block_diag(list(contact_follow(self.normals[self.dof_index], opts.contact_motion)),
                                   format="csr")
            self.B = (follow @ sp.kron(self.A, sp.identity(3), format="csr")).tocsr()
        self.M = (sp.identity(L.shape[0]) + lam * L).tocsc()  # the Sobolev metric of Eq. 16
        self.smooth = smoothing_operator(L, lam) if lam > 0 else (lambda G: G)
        self.mu = None  # Levenberg-Marquardt damping (Gauss-Newton steps)

    # -- evaluation -------------------------------------------------------------------------
    def objective(self, x=None) -> float:
        return objective_at(self.mesh, self.x if x is None else x, self.target)

    def _solve(self, x, p):
        return solve_equilibrium(self.sub_mesh, self.mat, x, self.sub_pinned, p, self.scene.gravity,
                                 bending=self.scene.bending, load=self.load, tol=self.scene.tol, ramp="none",
                                 throw=True)

    def value_grad(self, wrt: str, p=None):
        """D and its gradient with respect to "p" (float) or "x" ((n, 3), design rows), correspondences fixed."""
        tg = self.target
        corr = closest_points(self.x, self.F, tg.posed)
        solved = {}

        def D(V, q):
            solved["sol"] = self._solve(V, q)
            return point_to_plane(solved["sol"].x, self.F, corr, tg.posed, weights=tg.weights)

        if wrt == "p":
            val, g = jax.value_and_grad(lambda q: D(self.x, q))(float(p))
        else:
            val, g = jax.value_and_grad(lambda V: D(V, self.p))(self.x)
        if self.reuse is not None:  # the next relaxations' chord steps start from the exact Hessian here
            solved["sol"].context.carry(self.reuse)
        return float(val), (float(g) if wrt == "p" else np.asarray(g))

    def relax(self, x, p=None):
        """Interior (or full) equilibrium at p (default p*) with the pinned rows of x held; None if it fails."""
        p = self.p if p is None else p
        if self.sub is None:
            sol = solve_equilibrium(self.mesh, self.mat, x, self.pinned, p, self.scene.gravity,
                                    bending=self.scene.bending, load=self.load, tol=self.scene.tol, ramp="auto",
                                    reuse=self.reuse)
        else:
            sol = solve_interior(self.sub, self.mat, x, p, self.scene.gravity, bending=self.scene.bending,
                                 load=self.load, tol=self.scene.tol, reuse=self.reuse)
        return np.asarray(sol.x) if sol.converged else None

    # -- steps -------------------------------------------------------------------------------
    def optimal_pressure(self):
        """p* (Eq. 11) with the contact set frozen; sets self.p, relaxes to it (and re-fits the pose).

        With ``pressure_pose = "refit"`` the search minimises the reduced function
        min over the pose of D(p, pose): each evaluation fits the pose by ICP, and the
        derivative of D with respect to p at that pose is the reduced function's
        derivative (the pose is stationary there; envelope theorem).
        """
        refit = self.opts.icp and self.opts.pressure_pose == "refit"

        def value_grad(q):
            x = self.relax(self.x, q)
            if x is None:
                raise RuntimeError(f"interior solve failed at {q:g} Pa")
            self.x, self.p = x, q
            if refit:
                self.icp()
            return self.value_grad("p", q)

        p, history = secant_minimize(value_grad, self.p, self.opts.p_bounds, self.opts.p_tol, 25)
        x = self.relax(self.x, p)
        if x is None:
            raise RuntimeError(f"interior solve failed at p* = {p:g} Pa")
        self.x, self.p = x, p
        if refit:
            self.icp()
        return p, history

    def icp(self):
        res = icp_pose(self.x, self.F, self.target.points, self.target.R, self.target.t, self.target.weights,
                       dofs=self.opts.icp_dofs)
        self.target = self.target.with_pose(res.R, res.t)
        return res.D

    def global_step(self, eta):
        """One smoothed descent step with backtracking (Eq. 16); returns (D, eta used, halvings) or None."""
        D0, G = self.value_grad("x")
        S = np.asarray(self.smooth(self._project(self._pullback(G[self.dof_index]))))
        move = self._move(S)
        scale = float(np.max(np.linalg.norm(move, axis=1)))
        if not np.isfinite(scale) or scale == 0:
            return None
        eta = self.opts.step_length / scale if eta is None else eta
        for k in range(self.opts.max_halvings + 1):
            D = self._try(-eta * S, D0)
            if D is not None:
                return D, eta, k
            eta *= 0.5
        return None

    def optax_step(self, tx, opt_state):
        """One step of an optax transformation on the raw design gradient (ablation, no smoothing).

        L-BFGS directions are backtracked on D; other transformations (Adam) are
        taken as they come. Returns ((D, |update|, halvings) or None, new state).
        """
        D0, G = self.value_grad("x")
        g = self._project(self._pullback(G[self.dof_index]))
        params = getattr(self, "offset", np.zeros_like(g))
        updates, opt_state = tx.update(jnp.asarray(g), opt_state, jnp.asarray(params))
        u = np.asarray(updates)
        backtrack = self.opts.optimizer == "lbfgs"
        for k in range(self.opts.max_halvings + 1 if backtrack else 1):
            D = self._try(u, D0 if backtrack else np.inf)
            if D is not None:
                self.offset = params + u
                return (D, float(np.abs(u).max()), k), opt_state
            u = 0.5 * u
        return None, opt_state

    def _move(self, delta):
        """Design vertex displacements (n_design, 3) for design DOF displacements ``delta`` (N, 3)."""
        return (self._design_map() @ np.reshape(delta, -1)).reshape(-1, 3)

    def _pullback(self, G):
        """Gradient (N, 3) with respect to the design DOFs from one (n_design, 3) at the design vertices."""
        return (self._design_map().T @ np.reshape(G, -1)).reshape(-1, 3)

    def _design_map(self):
        """B (3 n_design, 3 N): design vertex displacements per design DOF displacement."""
        if self.B is None:
            raise ValueError('contact_motion = "history": this loop was built without the tangent of a recorded '
                             'deflation, so it cannot step')
        return self.B

    def _project(self, V):
        """Remove the components along the curve tangents (curve mode), (N, 3)."""
        if self.basis is None:
            return V
        return np.einsum("nij,nkj,nk->ni", self.basis, self.basis, V)

    def _try(self, delta, D0):
        """Move the design by ``delta`` (design DOFs, (N, 3)), relax; keep it if D drops below D0.

        With a trust radius, each node's displacement from the round's start is first clipped to it."""
        if self.radius is not None:
            off = self.nodes + delta - self.nodes0
            norm = np.linalg.norm(off, axis=1, keepdims=True)
            delta = off * np.minimum(1.0, self.radius / np.maximum(norm, 1e-300)) - (self.nodes - self.nodes0)
        x = self.x.copy()
        x[self.dof_index] += self._move(delta)
        x = self.relax(x)
        if x is None:
            return None
        D = self.objective(x)
        if not D < D0:
            return None
        self.x = x
        if self.opts.parametrization == "curve":
            self.nodes = self.nodes + delta
        return D

    def jacobian(self):
        """Residuals r (k,) (D = |r|^2) and their Jacobian (k, 3N) with respect to the design DOFs.

        dr/dx by autodiff per target point (sparse, correspondences fixed), chained
        with the sensitivity matrix of the interior equilibrium (Eq. 15).
        """
        tg = self.target
        corr = closest_points(self.x, self.F, tg.posed)
        face = np.asarray(corr.face)
        idx = self.F[face]  # (k, 3) vertices of each closest face
        r, Jt = _point_residuals(self.x[idx], np.asarray(corr.bary), tg.posed, np.sqrt(tg.weights))
        k = r.shape[0]
        cols = (3 * idx[:, :, None] + np.arange(3)).reshape(k, 9)
        Jx = sp.csr_matrix((np.asarray(Jt).reshape(k, 9).ravel(), (np.repeat(np.arange(k), 9), cols.ravel())),
                           shape=(k, 3 * self.mesh.n_vertices))
        sol = self._solve(self.x, self.p)
        sub_design = self.dof_index[self.sub_pinned[self.dof_index] & _in_mesh(self.sub_mesh)[self.dof_index]]
        S = sensitivity_matrix(sol, sub_design)  # (free dofs, 3 |sub_design|)
        free = np.nonzero(~np.repeat(self.sub_pinned, 3))[0]
        dd = (3 * sub_design[:, None] + np.arange(3)).ravel()
        Jd = Jx[:, free] @ S + Jx[:, dd].toarray()  # dr / d x_design (sub-problem design vertices)
        rows = np.searchsorted(self.dof_index, sub_design)
        A3 = self._design_map()[(3 * rows[:, None] + np.arange(3)).ravel()]  # design vertex dofs <- design DOFs
        J = np.asarray(A3.T @ Jd.T).T  # (k, 3N)
        if self.basis is not None:  # (k, 2N): the two normal directions per node
            J = np.einsum("knj,nji->kni", J.reshape(k, -1, 3), self.basis).reshape(k, -1)  # (k, cN)
        return np.asarray(r), J

    def gauss_newton_step(self):
        """A Levenberg-Marquardt step in the Sobolev metric M = I + lambda_s L; returns (D, mu, tries) or None."""
        r, J = self.jacobian()
        D0 = float(r @ r)
        JTJ, g = J.T @ J, J.T @ r
        c = 3 if self.basis is None else self.basis.shape[2]
        M3 = sp.kron(self.M, sp.identity(c)).toarray()
        if self.mu is None:
            self.mu = 1e-3 * np.trace(JTJ) / np.trace(M3)
        for k in range(self.opts.max_halvings + 1):
            a = -np.linalg.solve(JTJ + self.mu * M3, g).reshape(-1, c)
            delta = a if self.basis is None else np.einsum("nij,nj->ni", self.basis, a)
            D = self._try(delta, D0)
            if D is not None:
                self.mu = max(self.mu / 3, 1e-12 * np.trace(JTJ) / np.trace(M3))
                return D, self.mu, k
            self.mu *= 4
        return None

    # -- finalise ----------------------------------------------------------------------------
    def curves(self):
        """The support centerlines of the current design, machine coordinates, m."""
        if self.opts.parametrization == "curve":
            return [self.nodes[ids].copy() for ids in self.node_ids]
        out = []
        for i, s in enumerate(self.scene.supports):
            v = np.nonzero(self.curve == i)[0]
            centers = self.x[v] - self.scene.contact_radius(i) * self.normals[v]
            out.append(extract_curve(s.array, self.arc[v], centers, self.opts.curve_smoothing))
        return out


@jax.jit
def _point_residuals(tri, bary, posed, sw):
    """Point-to-plane residuals (k,) and their derivatives (k, 3, 3) with respect to the face vertices."""
    def one(t, b, y, w):
        n = jnp.cross(t[1] - t[0], t[2] - t[0])
        return w * jnp.dot(y - b @ t, n / jnp.linalg.norm(n))

    f = jax.vmap(jax.value_and_grad(one))
    return f(tri, bary, posed, sw)


def _normal_bases(nodes, chain) -> np.ndarray:
    """(N, 3, 2) orthonormal bases of the planes normal to the curve tangents at the nodes."""
    T = np.zeros_like(nodes)
    for a, b in chain:
        d = nodes[b] - nodes[a]
        d /= np.linalg.norm(d)
        T[a] += d
        T[b] += d
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    up = np.where(np.abs(T[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    b1 = up - np.sum(up * T, axis=1, keepdims=True) * T
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return np.stack([b1, np.cross(T, b1)], axis=2)


def plane_fit(P):
    """Best-fit (least-squares) plane of points P (m, 3): (centroid (3,), unit normal (3,))."""
    P = np.asarray(P, dtype=float)
    o = P.mean(0)
    return o, np.linalg.svd(P - o)[2][-1]


def _in_plane_bases(curves, nodes, node_ids, normal_bases) -> np.ndarray:
    """(N, 3, 1): per node, the direction normal to its centerline within its board's best-fit plane
    (from the first of ``normal_bases`` (N, 3, 2)); at a node two boards share, their planes'
    common line. Oriented upward."""
    planes = [plane_fit(c)[1] for c in curves]
    owners = [[] for _ in range(nodes.shape[0])]
    for k, ids in enumerate(node_ids):
        for i in ids:
            owners[i].append(k)
    out = np.zeros((nodes.shape[0], 3))
    for i, own in enumerate(owners):
        if len(own) >= 2:
            d = np.cross(planes[own[0]], planes[own[1]])
        else:
            n = planes[own[0]]
            d = normal_bases[i, :, 0] - (normal_bases[i, :, 0] @ n) * n
        d /= np.linalg.norm(d)
        out[i] = d if d[1] >= 0 else -d
    return out[:, :, None]


def _in_mesh(mesh) -> np.ndarray:
    """(n,) bool: vertices used by the mesh's faces."""
    used = np.zeros(mesh.n_vertices, bool)
    used[mesh.F.ravel()] = True
    return used


def _interpolation(curves, node_ids, which, arc, n_nodes):
    """(k, N) sparse map from node displacements to design-vertex displacements (linear in arc length)."""
    rows, cols, vals = [], [], []
    for i, c in enumerate(curves):
        r = np.nonzero(which == i)[0]
        s_nodes = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        j = np.clip(np.searchsorted(s_nodes, arc[r], side="right") - 1, 0, len(c) - 2)
        w = (arc[r] - s_nodes[j]) / (s_nodes[j + 1] - s_nodes[j])
        rows += [r, r]
        cols += [node_ids[i][j], node_ids[i][j + 1]]
        vals += [1 - w, w]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(which.size, n_nodes))


def design_mold(panel, scene: MachineScene, options: DesignOptions | None = None, *,
                checkpoint=None, resume: bool = False) -> MoldDesign:
    """Design support curves, p* and pose for ``panel`` on the machine ``scene``.

    Weingarten initialisation (:func:`initial_design`), then :func:`optimize_supports`.

    Args:
        panel: a :class:`~flexmold_jax.geometry.panels.Panel` (or its B-spline surface), panel frame, m.
        scene: the machine (membrane, material, schedule, contact); its supports are replaced.
        options: :class:`DesignOptions`.
        checkpoint: path of an ``.npz`` file written (atomically) after every step, when
            a round's steps end and when a round starts; it holds the best verified
            round too (its final machine state, not its event log).
        resume: continue from ``checkpoint`` if it exists. The loop continues as it
            would have (the Gauss-Newton damping included), except that an optax
            optimizer restarts its own state.

    Returns:
        :class:`MoldDesign` (metrics of the optimised and of the verified design).
    """
    opts = options or DesignOptions()
    t0 = time.perf_counter()
    scene0, init, fit, h0_eq7 = initial_design(panel, scene, opts)
    target = Target.from_panel(panel, init.R, init.t, samples=opts.target_samples)
    seconds = time.perf_counter() - t0
    design = optimize_supports(scene0, target, opts, checkpoint=checkpoint, resume=resume)
    timings = dict(design.timings, weingarten=seconds, total=design.timings["total"] + seconds)
    return dataclasses.replace(design, timings=timings, init=init, fit=fit, h0=float(init.h0 + _chosen_lift(design.h0_search)),
                               h0_eq7=float(h0_eq7))


def _start(scene: MachineScene, target: Target, opts: DesignOptions):
    """Deflate at ``scene.pressure``, build the loop on it, fit the pose and p*: (deflation, loop)."""
    first = deflate(scene, p=scene.pressure, progress=opts.progress)
    loop = _Loop(scene, first.x, first.pinned, first.contact_curve, first.pressure, target, opts, opts.trust_radius)
    if opts.icp:
        loop.icp()
    if opts.optimize_pressure:
        loop.optimal_pressure()
    return first, loop


def _tangent(scene: MachineScene, deflation, opts: DesignOptions):
    """The contact-history tangent of ``deflation`` for ``contact_motion = "history"`` (else None);
    a deflation kept without its history (a checkpoint's best round) is recorded again."""
    if opts.contact_motion != "history":
        return None
    if deflation.history is None:
        deflation = deflate(scene, p=deflation.pressure, progress=opts.progress, record=True)
    return support_tangent(scene, deflation)


def _support_height(scene: MachineScene) -> float:
    """Height y of the support centerlines' arc-length centroid, m: the h0 of Eq. 7 and of
    :func:`initial_supports` (a plain mean of the points weights densely sampled stretches more)."""
    return float(_centroid([s.array for s in scene.supports])[1])


def _chosen_lift(records) -> float:
    """The lift of the height the search kept (``MoldDesign.h0_search``), m; 0 without a search."""
    return next((r["lift_m"] for r in records if r["chosen"]), 0.0)


def _lifted(scene: MachineScene, target: Target, dy: float):
    """``scene`` with every support, and ``target`` with its pose, raised by ``dy``, m."""
    up = np.array([0.0, dy, 0.0])
    supports = _supports([s.array + up for s in scene.supports], scene.supports[0].radius)
    return dataclasses.replace(scene, supports=supports), target.with_pose(target.R, target.t + up)


_H_TOL = 1e-9  # m: heights this close to an end of h0_range count as inside (sums of steps round)


def _height_search(scene: MachineScene, target: Target, opts: DesignOptions):
    """The boards' height for ``h0 = "search"`` (see :class:`DesignOptions`), from the supports of ``scene``.

    Returns (deflation, loop, scene, records) of the height chosen; ``records`` as
    ``MoldDesign.h0_search``. A failed deflation at the first height is raised; at a
    later one it ends the search.
    """
    lo, hi = opts.p_bounds
    base = _support_height(scene)
    records, best, lift, direction = [], None, 0.0, 0.0
    while True:
        sc, tg = _lifted(scene, target, lift)
        try:
            first, loop = _start(sc, tg, opts)
        except (ValueError, ArithmeticError, RuntimeError) as err:
            if best is None:
                raise
            records.append(dict(lift_m=lift, error=str(err).splitlines()[0], chosen=False))
            break
        D = loop.objective()
        mae = table1_metrics(loop.x, sc.mesh.F, loop.target.posed)["mae_mm"]
        records.append(dict(lift_m=lift, p_star_pa=float(loop.p), D=float(D), mae_mm=float(mae), chosen=False))
        if best is not None and not D < best[-1]:
            break
        best = (first, loop, sc, len(records) - 1, D)
        move = 1.0 if loop.p >= hi - opts.p_tol else -1.0 if loop.p <= lo + opts.p_tol else 0.0
        if move == 0.0 or move == -direction:
            break
        direction, lift = move, lift + move * opts.h0_step
        if not opts.h0_range[0] - _H_TOL <= base + lift <= opts.h0_range[1] + _H_TOL:  # ends included, rounding or not
            break
    first, loop, sc, k, _ = best
    records[k]["chosen"] = True
    return first, loop, sc, tuple(records)


def optimize_supports(scene: MachineScene, target: Target, options: DesignOptions | None = None, *,
                      checkpoint=None, resume: bool = False) -> MoldDesign:
    """The simulation-based part of the design, from the supports of ``scene`` and the pose of ``target``.

    Deflate at ``scene.pressure``, find p*, run the local-global rounds with
    verification. Arguments as :func:`design_mold`; ``init`` and ``fit`` of the
    result are None.
    """
    opts = options or DesignOptions()
    timings = dict(weingarten=0.0, forward=0.0, optimize=0.0, extract=0.0, verify=0.0)
    t0 = time.perf_counter()
    scene0 = scene
    h_start = _support_height(scene)
    bbox = np.ptp(target.points, axis=0)
    metric = lambda x, tg: table1_metrics(x, scene0.mesh.F, tg.posed, bbox=bbox)

    saved = _load_checkpoint(checkpoint) if (resume and checkpoint is not None) else None
    t1 = time.perf_counter()
    if saved is None:
        if opts.h0 == "search":
            first, loop, scene0, searched = _height_search(scene0, target, opts)
        else:
            (first, loop), searched = _start(scene0, target, opts), ()
        if opts.contact_motion == "history":  # the first round's model: a recorded deflation at p*
            first = deflate(scene0, p=loop.p, progress=opts.progress, record=True)
            loop = _Loop(scene0, first.x, first.pinned, first.contact_curve, first.pressure, loop.target, opts,
                         opts.trust_radius, tangent=_tangent(scene0, first, opts))
            if opts.icp:
                loop.icp()
        state = dict(round=0, step=0, eta=None, history=[], metrics={"initial": metric(loop.x, loop.target)},
                     radius=opts.trust_radius, restarts=0, stepped=False, h0_search=list(searched),
                     start=(first.x, first.pinned, first.contact_curve, first.pressure))  # what the loop is built on
        state["history"].append(dict(round=0, step=0, D=loop.objective(), eta=0.0, halvings=0,
                                     pose=_pose(loop.target), mae_mm=state["metrics"]["initial"]["mae_mm"],
                                     boundary_mae_mm=state["metrics"]["initial"]["boundary_mae_mm"], seconds=0.0))
        snapshots = [loop.x.copy()]
        best = None
    else:
        state, loop, snapshots, best = _restore(saved, scene0, target, opts)
    timings["forward"] = time.perf_counter() - t1
    save = (lambda: _save_checkpoint(checkpoint, state, loop, snapshots, best)) if checkpoint is not None else (lambda: None)

    verification, vpose, last = None, None, best

    def outcome():  # what MoldDesign reports of the current round (copied: later rounds move on)
        return dict(round=state["round"], curves=curves, p=float(loop.p), target=loop.target, scene=final_scene,
                    x=loop.x.copy(), metrics=dict(state["metrics"]), verification=verification, vpose=vpose)

    bar = _bar(opts.progress, opts.max_steps * opts.rounds)
    while True:
        t2 = time.perf_counter()
        while state["step"] < opts.max_steps and not state["stepped"]:
            ts = time.perf_counter()
            if opts.icp:
                loop.icp()
            D_before = loop.objective()
            if opts.optimizer == "gauss-newton":
                step = loop.gauss_newton_step()
            elif opts.optimizer == "gradient":
                step = loop.global_step(state["eta"])
            else:
                if state.get("optax") is None:
                    state["optax"] = _optax(opts)
                    state["optax_state"] = state["optax"].init(jnp.zeros((loop.A.shape[1], 3)))
                step, state["optax_state"] = loop.optax_step(state["optax"], state["optax_state"])
            if step is None:
                state["stepped"] = True  # converged (or no descent): a resume with more steps verifies
                save()
                break
            D, eta_used, halvings = step
            state["step"] += 1
            state["eta"] = 1.5 * eta_used if opts.optimizer == "gradient" else None
            m = metric(loop.x, loop.target)
            state["history"].append(dict(round=state["round"], step=len(state["history"]), D=D, eta=eta_used,
                                         halvings=halvings, pose=_pose(loop.target), mae_mm=m["mae_mm"],
                                         boundary_mae_mm=m["boundary_mae_mm"], seconds=time.perf_counter() - ts))
            snapshots.append(loop.x.copy())
            bar.update(1)
            bar.set_postfix(D=f"{D:.3e}", mae=f"{m['mae_mm']:.3f} mm")
            state["stepped"] = D_before - D < opts.rel_tol * D_before  # a resume then goes straight to verifying
            save()
            if state["stepped"]:
                break
        state["metrics"]["optimized"] = metric(loop.x, loop.target)
        timings["optimize"] += time.perf_counter() - t2
        t3 = time.perf_counter()
        curves = loop.curves()
        try:
            final_scene = dataclasses.replace(scene0, supports=_supports(curves, scene0.supports[0].radius))
        except ValueError as err:  # e.g. neighbouring boards crossed: no machine is built from these
            if best is None:
                raise ValueError(f"design round {state['round']}: the extracted supports are not a valid scene "
                                 f"({err}); try fewer steps (max_steps) or more smoothing") from err
            warnings.warn(f"design round {state['round']}: the extracted supports are not a valid scene ({err}); "
                          f"returning round {best['round']}", RuntimeWarning, stacklevel=2)
            state["rounds"].append(dict(optimized=state["metrics"]["optimized"], verification=None, error=str(err)))
            break
        timings["extract"] += time.perf_counter() - t3
        outside = scene0.membrane.outside_bands(final_scene.supports, scene0.contact_radius(0))
        if outside:
            warnings.warn(f"design round {state['round']}: board(s) {list(outside)} left the mesh's fine bands "
                          "(placed around the initial boards), so the membrane meets them on the coarser grid; "
                          "widen membrane.band_half_width", RuntimeWarning, stacklevel=2)
        if not opts.verify:
            break
        t4 = time.perf_counter()
        verification = deflate(final_scene, p=loop.p, progress=opts.progress,
                               record=opts.contact_motion == "history")
        state["metrics"]["verification_fixed_pose"] = metric(verification.x, loop.target)
        res = icp_pose(verification.x, scene0.mesh.F, target.points, loop.target.R, loop.target.t, target.weights,
                       dofs=opts.icp_dofs)
        vpose = (res.R, res.t)
        state["metrics"]["verification"] = metric(verification.x, loop.target.with_pose(res.R, res.t))
        moved = None if loop.radius is None else float(np.max(np.linalg.norm(loop.nodes - loop.nodes0, axis=1)))
        state.setdefault("rounds", []).append(dict(optimized=state["metrics"]["optimized"],
                                                   verification=state["metrics"]["verification"],
                                                   trust_radius_m=loop.radius, moved_m=moved,
                                                   boards_outside_bands=list(outside)))
        timings["verify"] += time.perf_counter() - t4
        mae = state["metrics"]["verification"]["mae_mm"]
        last = dict(mae=mae, **outcome())
        improved = best is None or mae < best["mae"] - 1e-6  # 1 nm: ICP re-fits differ by ~1e-8 mm
        settled = (improved and best is not None and opts.round_tol is not None
                   and best["mae"] - mae < opts.round_tol * best["mae"])
        if improved:
            best = last
        radius = state.get("radius")
        state["restarts"] = 0 if improved or radius is None else state["restarts"] + 1
        if (settled or state["round"] + 1 >= opts.rounds
                or (opts.max_restarts is not None and state["restarts"] >= opts.max_restarts)):
            break
        # next round: continue from the machine's own state with the extracted pipes; with a trust
        # radius, a round that verified worse is discarded (restart from the best one, radius reduced)
        src = last
        if radius is not None and not improved:
            # half the discarded round's largest node move: half the radius alone repeats that
            # round exactly when the radius did not bind it
            if moved == 0.0:
                break  # the round moved nothing: no smaller radius changes it
            radius, src = 0.5 * moved, best
        if state["round"] + 2 == opts.rounds and opts.final_trust_radius is not None:
            radius = min(radius, opts.final_trust_radius)
        ver = src["verification"]
        state.update(round=state["round"] + 1, step=0, eta=None, radius=radius, stepped=False,
                     start=(ver.x, ver.pinned, ver.contact_curve, src["p"]))
        loop = _Loop(src["scene"], ver.x, ver.pinned, ver.contact_curve, src["p"], src["target"].with_pose(*src["vpose"]),
                     opts, radius, tangent=_tangent(src["scene"], ver, opts))
        if opts.optimize_pressure and opts.pressure_each_round:
            loop.optimal_pressure()
        scene0 = src["scene"]
        save()
    bar.close()
    timings["total"] = time.perf_counter() - t0
    if best is None:  # no verification: the last round
        best = last = outcome()
    out = best if opts.keep_best else last
    tg = out["target"]
    searched = tuple(state.get("h0_search", ()))
    return MoldDesign(out["curves"], out["p"], tg.R, tg.t, out["scene"], out["x"], out["metrics"],
                      tuple(state["history"]), tuple(snapshots), timings, None, None, out["verification"], tg,
                      h_start + _chosen_lift(searched), float("nan"), tuple(state.get("rounds", ())), out["vpose"], out["round"],
                      searched)


def _optax(opts: DesignOptions):
    import optax

    if opts.optimizer == "adam":
        return optax.adam(opts.learning_rate)
    return optax.chain(optax.scale_by_lbfgs(), optax.scale(-1.0))


def _save_checkpoint(path, state, loop: _Loop, snapshots, best=None):
    """Everything needed to continue the loop, and the best verified round so far (npz, written atomically)."""
    import json

    from ..output import atomic_path

    x0, pinned, curve, p = state["start"]
    meta = dict(round=state["round"], step=state["step"], eta=state["eta"], history=state["history"],
                metrics=state["metrics"], rounds=state.get("rounds", []), p=loop.p, radius=state.get("radius"),
                restarts=state["restarts"], stepped=state["stepped"], mu=loop.mu, h0_search=state.get("h0_search", []),
                start_p=float(p),
                R=np.asarray(loop.target.R).tolist(), t=np.asarray(loop.target.t).tolist(),
                n_curves=len(loop.scene.supports))
    arrays = {f"support_{i}": s.array for i, s in enumerate(loop.scene.supports)}
    if loop.opts.parametrization == "curve":
        arrays["nodes"] = loop.nodes
    if best is not None:
        ver = best["verification"]
        meta["best"] = dict(mae=best["mae"], round=best["round"], p=best["p"], metrics=best["metrics"],
                            R=np.asarray(best["target"].R).tolist(), t=np.asarray(best["target"].t).tolist(),
                            vR=np.asarray(best["vpose"][0]).tolist(), vt=np.asarray(best["vpose"][1]).tolist(),
                            ver_p=ver.pressure, ver_p_inflate=ver.inflate_pressure)
        arrays.update({f"best_curve_{i}": c for i, c in enumerate(best["curves"])},
                      best_x=best["x"], best_ver_x=ver.x, best_ver_pinned=ver.pinned, best_ver_curve=ver.contact_curve)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, meta=json.dumps(meta), x=loop.x, start_x=x0, start_pinned=pinned, start_curve=curve,
                     snapshots=np.asarray(snapshots), **arrays)


def _load_checkpoint(path):
    from pathlib import Path

    if not Path(path).exists():
        return None
    import json

    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["meta"] = json.loads(str(data["meta"]))
    return data


def _restore(saved, scene0, target, opts):
    """(state, loop, snapshots, best) from a checkpoint. The best round's verification keeps
    its final state (positions, pinned set, contact curves, pressures), not its event log."""
    meta = saved["meta"]
    pipe_r = scene0.supports[0].radius
    scene = dataclasses.replace(scene0, supports=_supports([saved[f"support_{i}"] for i in range(meta["n_curves"])],
                                                           pipe_r))
    tangent = None
    if opts.contact_motion == "history":  # the event log is not saved: record the start's deflation again
        start = deflate(scene, p=meta.get("start_p", meta["p"]), record=True)
        if not np.array_equal(start.pinned, saved["start_pinned"]):
            warnings.warn("resume: the re-recorded deflation has another contact set than the checkpoint's start",
                          RuntimeWarning, stacklevel=3)
        tangent = _tangent(scene, start, opts)
    loop = _Loop(scene, saved["start_x"], saved["start_pinned"], saved["start_curve"], meta["p"],
                 target.with_pose(np.asarray(meta["R"]), np.asarray(meta["t"])), opts, meta.get("radius"),
                 tangent=tangent)
    loop.x, loop.mu = saved["x"].copy(), meta.get("mu")
    if "nodes" in saved:
        loop.nodes = saved["nodes"].copy()
    state = dict(round=meta["round"], step=meta["step"], eta=meta["eta"], history=meta["history"],
                 metrics=meta["metrics"], rounds=meta["rounds"], radius=meta.get("radius"),
                 restarts=meta.get("restarts", 0), stepped=meta.get("stepped", False),
                 h0_search=meta.get("h0_search", []), start=(saved["start_x"], saved["start_pinned"], saved["start_curve"], meta["p"]))
    best = None
    if "best" in meta:
        b = meta["best"]
        curves = [saved[f"best_curve_{i}"] for i in range(meta["n_curves"])]
        x = saved["best_ver_x"]
        ver = DeflationResult(Solution(x, Status.CONVERGED, 0, float("nan"), float("nan")), saved["best_ver_pinned"],
                              saved["best_ver_curve"], b["ver_p"], b["ver_p_inflate"])
        best = dict(mae=b["mae"], round=b["round"], curves=curves, p=b["p"], metrics=b["metrics"], x=saved["best_x"],
                    target=target.with_pose(np.asarray(b["R"]), np.asarray(b["t"])),
                    scene=dataclasses.replace(scene0, supports=_supports(curves, pipe_r)), verification=ver,
                    vpose=(np.asarray(b["vR"]), np.asarray(b["vt"])))
    return state, loop, list(saved["snapshots"]), best


def _pose(target: Target) -> dict:
    return dict(R=np.asarray(target.R).tolist(), t=np.asarray(target.t).tolist())


def _bar(enabled, total):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc="designing", unit="step", disable=not enabled)
