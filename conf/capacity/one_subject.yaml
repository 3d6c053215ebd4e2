# @package _global_
# Capacity check: PHRIT trained on one subject's six training poses (subject 1) and tested on
# them, each with the subject's trained γ and its registration's keypoints (`make capacity`).
tag: capacity_one_subject
data:
  train_scans:
    subjects: [1]
  num_val: 2
  test_splits: [train]
trainer:
  max_steps: 3000                 # where the check reaches its target (docs/capacity.md)
  check_val_every_n_epoch: 250    # six scans, batch 8: one step per epoch
task:
  evaluation:
    keypoint_fit: null
