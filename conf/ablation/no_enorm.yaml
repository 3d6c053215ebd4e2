# @package _global_
# Paper ablation "w/o E_norm": the normal term through the deformation field is dropped (not
# computed; its weight is then unused).
tag: no_enorm
label: w/o E_norm
task:
  normal_term: false
