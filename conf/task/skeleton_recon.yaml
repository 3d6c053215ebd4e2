# The skeleton-driven benchmark (phrit.tasks.skeleton_recon): every method meshed from the
# skeleton alone and scored by the same metric code. Disable one with task.methods.<name>=null.
defaults:                      # the occupancy block, written once (task/method/occupancy.yaml)
  - method@methods.nasa: occupancy
  - method@methods.halo: occupancy
  - method@methods.halo_kp: occupancy
  - _self_
_target_: phrit.tasks.skeleton_recon.SkeletonReconTask
output_dir: ${hydra:runtime.output_dir}
title: Skeleton-driven reconstruction
methods:
  nasa:
    label: NASA
    inputs: GT bone transformations
    checkpoint: ${bench_dir}/nasa/checkpoints/last.ckpt
  halo:
    label: HALO
    inputs: GT bone transformations
    checkpoint: ${bench_dir}/halo/checkpoints/last.ckpt
  halo_kp:
    label: HALO (keypoints)
    inputs: keypoints
    checkpoint: ${bench_dir}/halo_kp/checkpoints/last.ckpt
  lbs:
    label: LBS oracle (fitted MANO-format model)
    inputs: GT pose and shape
    _target_: phrit.baselines.reconstruct.LbsOracle
  phrit:
    label: PHRIT
    inputs: keypoints (mean γ)
    _target_: phrit.baselines.reconstruct.PhritReconstructor
    checkpoint: ${bench_dir}/phrit/checkpoints/last.ckpt
    resolution: 128            # canonical mesh, extracted once (cached beside the checkpoint)
metrics:                       # docs/design.md §5
  n_points: 100000
  n_samples: 100000
  padding: 0.1
  seed: 0
figure:
  hands: 3
  columns: [halo_kp, phrit]
  error_vmax_mm: 5.0
