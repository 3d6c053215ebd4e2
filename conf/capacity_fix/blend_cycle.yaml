# @package _global_
# E_cycle through the inference layer's map: each surface point's canonical image posed by the
# skinning-weighted blend of the parts' DeformNets (the paper's §3.3 layer), not by its own part
# only (phrit.objectives.blended_posing), so every part's g_j is trained wherever the layer
# blends it.
task:
  cycle: blend
