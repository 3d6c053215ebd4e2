# An occupancy baseline (NASA / HALO) in the skeleton-driven benchmark: meshed by MISE
# (phrit.baselines.reconstruct.OccupancyReconstructor). task/skeleton_recon.yaml places it at
# methods.nasa, methods.halo and methods.halo_kp and adds each one's label and checkpoint.
_target_: phrit.baselines.reconstruct.OccupancyReconstructor
resolution: 129            # final samples per axis (128 cells)
initial_resolution: 33     # MISE coarse grid
padding: 0.03              # metres around the keypoints' box
