# @package _global_
# Paper ablation "w/o E_norm": the normal term through the deformation field is dropped.
tag: no_enorm
task:
  weights:
    normal: 0.0
