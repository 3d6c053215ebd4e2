# @package _global_
# HALO (Karunratanakul et al. 2021) with the ground-truth bone transformations and the
# bone-length code (the paper's "HALO" row).  make train EXP=halo
defaults:
  - override /data: occupancy
  - override /task: occupancy
name: halo
tag: gt_transforms
test: false
task:
  network:
    frames: ground_truth
    shape_code: true
trainer:
  max_steps: 1500             # ~10 min on 2 CPU cores
