# @package _global_
# blend_cycle and lr_decay together.
defaults:
  - blend_cycle
  - lr_decay
