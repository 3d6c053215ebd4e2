"""MANO-format hands: the LBS layer (:mod:`phrit.mano.layer`), its fitter (:mod:`phrit.mano.fit`).

Rotations live in :mod:`phrit.geometry.transforms` and are re-exported here for the callers
that know them as MANO tools.
"""

from phrit.geometry.transforms import (
    axis_angle_to_matrix,
    batch_rodrigues,
    matrix_to_axis_angle,
    mirror_axis_angle,
)
from phrit.mano.fit import ManoFit, chamfer_l1, fit_to_keypoints, fit_to_points, fit_to_vertices
from phrit.mano.layer import ManoLayer, ManoOutput, registration_keypoints

__all__ = [
    "ManoFit",
    "ManoLayer",
    "ManoOutput",
    "axis_angle_to_matrix",
    "batch_rodrigues",
    "chamfer_l1",
    "fit_to_keypoints",
    "fit_to_points",
    "fit_to_vertices",
    "matrix_to_axis_angle",
    "mirror_axis_angle",
    "registration_keypoints",
]
