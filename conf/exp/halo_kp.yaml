# @package _global_
# HALO from keypoints only: keypoint-derived frames (LCS) and the bone-length code (the
# paper's "HALO (Keypoints)" row).  make train EXP=halo_kp
defaults:
  - override /data: occupancy
  - override /task: occupancy
name: halo_kp
tag: keypoints
test: false
task:
  network:
    frames: keypoints
    shape_code: true
trainer:
  max_steps: 1500             # ~10 min on 2 CPU cores
