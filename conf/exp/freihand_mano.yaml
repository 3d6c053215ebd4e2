# @package _global_
# Image benchmark (freihand), head=mano: trained by make bench-freihand
# (python -m phrit.cli.train exp=freihand_mano).
defaults:
  - /backbone: resnet18
  - /head: mano
  - override /data: images
  - override /task: image_recon
  - override /callbacks: images
name: freihand_mano
data:
  dataset: freihand
  val_samples: 4              # the last training samples validate (gs only)
trainer:
  max_steps: 400                # CPU default (size=paper: 25 epochs)
  check_val_every_n_epoch: null
  val_check_interval: 100
