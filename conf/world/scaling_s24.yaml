# The scaling study's world with 24 training subjects x 6 poses (`make scaling`, docs/scaling.md):
# the default world plus 18 training subjects, the next model-fit identities, whose scans are
# drawn apart (phrit.world.generate), so its test scans, their truths, the other training
# scans and the MANO-format model are bitwise the default world's. No image sets (the study
# reads scans only).
defaults:
  - default
  - _self_
name: scaling_s24
out_dir: ${hydra:runtime.cwd}/data/world-scaling_s24
scans:
  extra_train_subjects: 18
images:
  enabled: false
