"""Inverse design (paper Sec. 4.2-5.4): target and p*, Weingarten initialisation, the local-global loop.

Modules, one idea each: :mod:`.options` (DesignOptions, the recommended settings
as defaults; :class:`Ablations` apart), :mod:`.pressure` (Target, D, p*),
:mod:`.weingarten` and :mod:`.supports` (the initialisation), :mod:`.parametrization`
(what a design moves), :mod:`.step` and :mod:`.optimizers` (one local-global step),
:mod:`.search` (the start and the height search), :mod:`.rounds` (rounds and
verification), :mod:`.checkpoint`, :mod:`.pipeline` (:func:`design_mold`), and
:mod:`.icp`, :mod:`.objective`, :mod:`.smoothing`, :mod:`.curves`, :mod:`.metrics`;
:mod:`.reachable` makes targets of the machine's own membranes, the test of a design loop.
:mod:`.screen` checks a panel before a design (:func:`check_panel`); :mod:`.seams` measures where
facade panels meet and continues their designs toward each other (:func:`redesign`).
"""
from .curves import arc_parameter, extract_curve
from .icp import IcpResult, icp_pose
from .metrics import distances, error_vectors, table1_metrics
from .objective import Correspondence, closest_points, point_to_plane, point_to_point
from .options import Ablations, DesignOptions
from .parametrization import contact_follow
from .pipeline import design_mold, initial_design
from .pressure import PressureResult, Target, objective_at, optimal_pressure
from .result import DesignResult, RoundOutcome
from .rounds import optimize_supports
from .screen import PanelCheck, check_panel
from .seams import DesignStart, Seam, SeamOptions, facade_seams, redesign, seam_metrics
from .smoothing import ring_laplacian, smoothing_operator
from .supports import InitialSupports, initial_height, initial_supports
from .weingarten import WeingartenFit, WeingartenOptions, weingarten_fit
from .weingarten_relation import k_abs_k, relation_residual

__all__ = ["arc_parameter", "extract_curve", "IcpResult", "icp_pose", "distances", "error_vectors", "table1_metrics",
           "Correspondence", "closest_points", "point_to_plane", "point_to_point", "Ablations", "DesignOptions",
           "contact_follow", "design_mold", "initial_design", "PressureResult", "Target", "objective_at",
           "optimal_pressure", "PanelCheck", "check_panel", "DesignResult", "RoundOutcome", "optimize_supports", "ring_laplacian",
           "smoothing_operator", "InitialSupports", "initial_height", "initial_supports", "WeingartenFit",
           "WeingartenOptions", "k_abs_k", "relation_residual", "weingarten_fit", "DesignStart", "Seam", "SeamOptions",
           "facade_seams", "redesign", "seam_metrics"]
