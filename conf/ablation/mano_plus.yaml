# @package _global_
# Paper ablation "E_mano+": correspondences on the registration upsampled x10 by barycentric
# points instead of its vertices.
tag: mano_plus
label: E_mano+
task:
  correspondence:
    _target_: phrit.training.objectives.barycentric_correspondences
    factor: 10
