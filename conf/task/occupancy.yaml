# A part-based occupancy network (phrit.baselines.occupancy): NASA's D-model, or HALO with the
# bone-length code; exp=nasa | halo | halo_kp choose the frames and the code. CPU sizes.
_target_: phrit.tasks.occupancy.OccupancyTask
network:
  frames: keypoints            # ground_truth (bone transformations) | keypoints (LCS frames)
  shape_code: true             # HALO's bone-length code (NASA: false)
  pose_code_dim: 4             # NASA's per-part projection of the root offsets
  shape_code_dim: 4
  hidden: 64
  layers: 4
  point_scale: 0.05
  length_scale: 0.1
  smooth_max_beta: 10.0        # training blend; inference uses the max
  softplus_beta: 100.0
  level0_frames: propagate     # as PHRIT's (phrit.layer.model)
loss:
  part_weight: 0.5             # NASA's part-wise term
optimizer:
  lr: 1.0e-3
  milestones: [0.5, 0.75]
  gamma: 0.5
