# @package _global_
# NASA (Deng et al. 2020) on the scans: occupancy parts driven by the ground-truth bone
# transformations, no shape code.  make train EXP=nasa
defaults:
  - override /data: occupancy
  - override /task: occupancy
name: nasa
tag: gt_transforms
test: false                    # scored by the skeleton-driven benchmark (exp=yt3d)
task:
  network:
    frames: ground_truth
    shape_code: false
trainer:
  max_steps: 1500             # ~10 min on 2 CPU cores
