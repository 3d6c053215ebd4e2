# @package _global_
# NASA / HALO at GPU scale (size=paper with task=occupancy): batch 32, wider part MLPs and
# HALO-like sample counts, 1000 epochs. Our choice of sizes (NASA: 4 layers x 40 per part).
trainer:                       # the paper schedule on one GPU (as trainer/gpu.yaml; a
  accelerator: gpu             # config group cannot be switched from here)
  max_epochs: 1000
  max_steps: -1
  check_val_every_n_epoch: 50
  log_every_n_steps: 20
data:
  batch_size: 32
  num_workers: 8
  num_points: 4096
  pool_size: 131072
task:
  network:
    hidden: 128
    layers: 5
    shape_code_dim: 8
