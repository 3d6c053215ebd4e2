# @package _global_
# Paper scale on a GPU: the full-size world (make data WORLD=full) or the real MANO scans,
# batch 32, 1000 epochs, IGR-sized RefNet, wider DeformNets.
defaults:
  - override /trainer: gpu
name: mano_paper
data:
  root: ${hydra:runtime.cwd}/data/world-full/scans
  model_path: ${hydra:runtime.cwd}/data/world-full/mano/MANO_RIGHT.pkl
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
