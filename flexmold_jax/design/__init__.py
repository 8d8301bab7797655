"""Inverse design (paper Sec. 4.3, 5.4): the proximity objective and, later, the local-global loop."""
from .objective import Correspondence, closest_points, point_to_plane, point_to_point
from .supports import InitialSupports, initial_height, initial_supports
from .weingarten import WeingartenFit, WeingartenOptions, k_abs_k, relation_residual, weingarten_fit
