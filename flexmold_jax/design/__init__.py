"""Inverse design (paper Sec. 4.2-5.4): objective, Weingarten initialisation, local-global loop, outputs."""
from .curves import arc_parameter, extract_curve
from .icp import IcpResult, icp_pose
from .metrics import distances, error_vectors, table1_metrics
from .mold import DesignOptions, MoldDesign, design_mold, initial_design, optimize_supports
from .objective import Correspondence, closest_points, point_to_plane, point_to_point
from .smoothing import ring_laplacian, smoothing_operator
from .supports import InitialSupports, initial_height, initial_supports
from .weingarten import WeingartenFit, WeingartenOptions, k_abs_k, relation_residual, weingarten_fit
