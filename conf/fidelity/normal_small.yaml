# @package _global_
# Balance of the terms: E_norm weighted 0.3 instead of 1. On the calibrated world the scans'
# normals are PCA estimates over noisy, holed points, and E_norm is the largest term (0.15 at
# step 500 against ~0.01 for E_SDF): this run asks whether it over-pulls the surface.
tag: fidelity_normal_small
task:
  weights:
    normal: 0.3
