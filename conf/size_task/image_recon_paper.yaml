# @package _global_
# The image heads at the paper's scale on a GPU (size=paper with task=image_recon): I2L-MeshNet's
# ResNet-50 at full width, 256² crops, 64-bin heatmaps, batch 32, on the full-size world.
trainer:
  accelerator: gpu
  max_epochs: 25
  max_steps: -1
  check_val_every_n_epoch: 1
  val_check_interval: null
  log_every_n_steps: 50
data:
  root: ${paths.world}/${data.dataset}
  crop_size: 256
  batch_size: 32
  num_workers: 8
  val_samples: 256
task:
  backbone:
    depth: 50
    width: 1.0
  pose:
    deconv: [256, 256, 256]
    depth_bins: 64
  phrit_resolution: 128
  losses:
    chamfer_points: 8192
    depth_points: 4096
  optimizer:
    lr: 1.0e-4
