# @package _global_
# E_O with α = 100 / m (e⁻¹ at 1 cm, a finger's radius) in the warm start and in training.
tag: fidelity_alpha_100
task:
  sampling:
    alpha: 100.0
