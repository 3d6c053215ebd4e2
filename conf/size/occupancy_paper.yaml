# @package _global_
# NASA / HALO at GPU scale, added to exp=nasa|halo|halo_kp:  +size=occupancy_paper
# (make bench-yt3d YT3D_SCALE=paper). The full-size world, batch 32, wider part MLPs and
# HALO-like sample counts, 1000 epochs. Our choice of sizes (NASA: 4 layers x 40 per part).
defaults:
  - override /trainer: gpu
data:
  root: ${hydra:runtime.cwd}/data/world-full/scans
  model_path: ${hydra:runtime.cwd}/data/world-full/mano/MANO_RIGHT.pkl
  batch_size: 32
  num_workers: 8
  num_points: 4096
  pool_size: 131072
task:
  network:
    hidden: 128
    layers: 5
    shape_code_dim: 8
trainer:
  max_steps: -1                # the gpu trainer's 1000 epochs
