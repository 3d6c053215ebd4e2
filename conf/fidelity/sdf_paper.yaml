# @package _global_
# Balance of the terms: E_SDF weighted 0.1, the paper's weight, instead of the default 1. At 0.1
# E_norm dominates the loss (0.10 against 0.001 for w_S·E_SDF) and the level set is held loosely.
tag: fidelity_sdf_paper
task:
  weights:
    sdf: 0.1
