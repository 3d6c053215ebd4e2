# @package _global_
# Capacity check: PHRIT trained on one training scan (01_01r) and tested on it, with its own
# trained γ and the registration's keypoints (`make capacity`). The model can see nothing but
# this scan, so its test error against the scan's floor says what the representation and the
# objective can reach at all.
tag: capacity_one_scan
data:
  train_scans:
    names: [01_01r]
  num_val: 1
  test_splits: [train]
trainer:
  max_steps: 6000                 # where the check reaches its target (docs/capacity.md)
  check_val_every_n_epoch: 250    # one scan: one step per epoch
task:
  evaluation:
    keypoint_fit: null
