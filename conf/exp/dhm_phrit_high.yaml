# @package _global_
# Image benchmark (dhm), head=phrit_high: trained by make bench-dhm
# (python -m phrit.cli.train exp=dhm_phrit_high).
defaults:
  - /backbone: resnet18
  - /head: phrit_high
  - override /data: images
  - override /task: image_recon
  - override /callbacks: images
name: dhm_phrit_high
data:
  dataset: dhm
trainer:
  max_steps: 300                # CPU default (size=paper: 25 epochs)
  check_val_every_n_epoch: null
  val_check_interval: 100
