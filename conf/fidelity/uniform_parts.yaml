# @package _global_
# Every kept surface point counts once: the palm (~37 % of the area, capped at `cap` points per
# scan) is under-weighted ~6× in E_SDF, E_norm and E_cycle.
tag: fidelity_uniform_parts
task:
  sampling:
    part_weighting: uniform
