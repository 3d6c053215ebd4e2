# @package _global_
# Balance of the terms: E_norm weighted 1, the paper's weight, instead of the default 0.3. On the calibrated world the scans' normals are PCA estimates over noisy, holed
# points and E_norm is the largest term (0.15 at step 500 against ~0.01 for E_SDF): at weight 1
# it fits their noise (docs/results/2026-12-15-fidelity-calibrated-world.md).
tag: fidelity_normal_paper
task:
  weights:
    normal: 1.0
