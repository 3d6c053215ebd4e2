# @package _global_
# Image benchmark (dhm), head=phrit_low: trained by make bench-dhm
# (python -m phrit.cli.train exp=dhm_phrit_low).
defaults:
  - /backbone: resnet18
  - /head: phrit_low
  - override /data: images
  - override /task: image_recon
  - override /callbacks: images
name: dhm_phrit_low
data:
  dataset: dhm
trainer:
  max_steps: 300                # CPU default (size=paper: 25 epochs)
  check_val_every_n_epoch: null
  val_check_interval: 100
