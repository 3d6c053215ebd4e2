# @package _global_
# E_cycle weighted 1 instead of 0.1: the forward DeformNets g_i (which make the output mesh)
# learn only through E_cycle, so their distance from inverting g_i⁻¹ (which E_SDF trains) is
# set by this weight.
task:
  weights:
    cycle: 1.0
