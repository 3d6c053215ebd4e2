# @package _global_
# Balance of the terms: E_mano weighted 0.01 instead of 0.1 (on top of the default). On the
# calibrated world the registrations are LBS fits to the scans started from perturbed landmarks
# (AUDIT.md: 3-4 mm from the truth's correspondence), and E_mano's residual stays ~5 mm in
# training: at 0.1 it is the largest force on the deformation after E_SDF.
tag: fidelity_mano_small
task:
  weights:
    mano: 0.01
