# The scaling study's world with 12 training subjects x 12 poses (`make scaling`,
# docs/scaling.md): scaling_s12 with 6 more poses for every training subject, drawn apart
# (phrit.world.generate), so the test scans, their truths and the MANO-format model are
# bitwise the default world's. As many scans as scaling_s24 (144), spread over poses instead.
defaults:
  - default
  - _self_
name: scaling_s12_p12
out_dir: ${hydra:runtime.cwd}/data/world-scaling_s12_p12
scans:
  extra_train_subjects: 6
  extra_train_poses: 6
images:
  enabled: false
