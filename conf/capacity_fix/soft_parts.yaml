# @package _global_
# Each scan point's part drawn from its nearest registration vertex's skinning weights instead
# of the largest one (phrit.data.scans, part_assignment): every part's DeformNets are trained
# over the whole region where the inference layer blends them. Measured with the paper's E_cycle
# (docs/capacity.md), so it keeps that too.
data:
  part_assignment: weights
task:
  cycle: part
