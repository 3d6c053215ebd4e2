# @package _global_
# PHRIT at the paper's scale on a GPU (size=paper with task=hand_model): batch 32, 1000 epochs
# (the gpu trainer), IGR-sized RefNet, wider DeformNets.
trainer:                       # the paper schedule on one GPU (as trainer/gpu.yaml; a
  accelerator: gpu             # config group cannot be switched from here)
  max_epochs: 1000
  max_steps: -1
  check_val_every_n_epoch: 50
  log_every_n_steps: 20
data:
  batch_size: 32
  num_workers: 8
  num_surface: 8192
task:
  network:
    refnet:
      hidden: 256
      layers: 8
      skip_in: [4]
    deformnet:
      hidden: 128
  sampling:
    cap: 512
    mano_cap: 128
    num_off: 8192
  validation:
    resolution: 128
  evaluation:
    resolution: 256
