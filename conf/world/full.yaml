# Full size, mirroring MANO's scans: 31 subjects x 51 poses for training, 50 test scans.
defaults:
  - default
  - _self_
name: full
out_dir: ${hydra:runtime.cwd}/data/world-full
model_fit:
  identities: 31
  poses_per_identity: 20
scans:
  train_subjects: 31
  train_poses: 51
  test_subjects: 25
  test_poses_per_subject: 2
yt3d:
  train_sequences: 40
  test_sequences: 10
  frames: 30
freihand:
  training: 2000
  evaluation: 400
  refine_iterations: 2        # the world's true hands (18,514 vertices)
images:                       # for a GPU machine (EGL on the GPU) with many cores
  workers: 8
  freihand:
    image_size: 224
  dhm:
    refine_iterations: 2
    train_poses: 120
    test_poses: 30
    frames_per_pose: 4
    cameras: 16
    width: 512
    height: 334
    distance: 0.8
    scan_stride: 1
