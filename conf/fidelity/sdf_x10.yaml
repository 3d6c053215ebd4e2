# @package _global_
# Balance of the terms: E_SDF weighted 1 instead of the paper's 0.1 (E_norm dominates the loss).
tag: fidelity_sdf_x10
task:
  weights:
    sdf: 1.0
