# The scaling study's world with 12 training subjects x 6 poses (`make scaling`, docs/scaling.md):
# the default world plus 6 training subjects, the next model-fit identities, whose scans are
# drawn apart (phrit.world.generate), so its test scans, their truths, the other training
# scans and the MANO-format model are bitwise the default world's. No image sets (the study
# reads scans only).
defaults:
  - default
  - _self_
name: scaling_s12
out_dir: ${hydra:runtime.cwd}/data/world-scaling_s12
scans:
  extra_train_subjects: 6
images:
  enabled: false
