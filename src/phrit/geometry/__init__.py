"""Geometry shared by the metrics, the data, the world and the models (pure numpy / torch).

* :mod:`phrit.geometry.sampling`: area-uniform surface samples (the one sampler);
* :mod:`phrit.geometry.winding`: generalised winding number, inside test of closed meshes;
* :mod:`phrit.geometry.closest`: exact closest points on a mesh (point-to-mesh distance);
* :mod:`phrit.geometry.transforms`: rotations and the kinematic chain.

Nothing here knows of Lightning, datasets or metrics; :mod:`phrit.benchmarks.metrics` builds on it.
"""

from phrit.geometry.closest import closest_points_on_mesh
from phrit.geometry.sampling import SurfaceSampler, sample_barycentric, sample_surface
from phrit.geometry.transforms import (
    axis_angle_to_matrix,
    kinematic_chain,
    lbs_transforms,
    matrix_to_axis_angle,
    mirror_axis_angle,
    skinning_transforms,
)
from phrit.geometry.winding import check_closed, contains, winding_number

__all__ = [
    "axis_angle_to_matrix",
    "check_closed",
    "closest_points_on_mesh",
    "contains",
    "kinematic_chain",
    "lbs_transforms",
    "matrix_to_axis_angle",
    "mirror_axis_angle",
    "SurfaceSampler",
    "sample_barycentric",
    "sample_surface",
    "skinning_transforms",
    "winding_number",
]
