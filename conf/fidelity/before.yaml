# @package _global_
# Every fidelity choice undone at once (the `before` row of `make fidelity`): α = 100 / m, E_SDF
# of the warm start in metres, 300 warm-start steps at a constant lr, capped parts' points
# weighted uniformly, w_S 0.1, w_n 1, no E_template.
tag: fidelity_before
task:
  weights:
    sdf: 0.1
    normal: 1.0
    template: 0.0
  sampling:
    alpha: 100.0
    part_weighting: uniform
  warmup:
    steps: 300
    lr: 1.0e-3
    final_lr_fraction: 1.0
    length_unit: 1.0
