# PHRIT (paper §3): RefNet + part DeformNets / InvDeformNets trained through the deformation
# field with the seven terms (+ E_template, README). CPU-sized networks; size=paper sets the paper-scale ones
# (conf/size_task/hand_model_paper.yaml).
_target_: phrit.tasks.hand_model.HandModelTask
template: ${data.model_path}   # the MANO-format model: its rest mesh is the canonical template
num_identities: null           # rows of γ: phrit.cli.train fills in the datamodule's training subjects
normal_term: true              # E_norm through the deformation field (ablation=no_enorm: false)
fused_step: true               # shared network calls (false: the term-by-term reference step, slower)
cycle: blend                   # E_cycle through the layer's blend of the parts (docs/capacity.md); part: the paper's, own part only
network:
  level0_frames: propagate     # smooth through a fist (see phrit.layer.model)
  box_padding: 0.15            # canonical box = template bbox grown by this fraction per side
  refnet:
    hidden: 128
    layers: 6
    skip_in: [3]
    pos_enc_freqs: 0
    softplus_beta: 100.0
    sphere_radius: 0.08        # metres, geometric initialisation
    scale: 0.1                 # metres per network unit
  deformnet:                   # g_i; the InvDeformNets g_i^-1 use the same unless set below
    hidden: 64
    layers_per_stage: 2
    stages: 4                  # N + 1 residual stages (deformation skip connections)
    form: skip                 # skip | holistic (ablation=no_skip)
    point_scale: 0.05
  inv_deformnet: null
  bone_encoder:
    hidden: 64
weights:                       # the paper's (§4 Implementation details), but w_S 1, w_n 0.3, w_t 1 (README)
  sdf: 1.0
  normal: 0.3                  # the scans' PCA normals are noisy: at 1 E_norm fits their noise (README)
  cycle: 0.1
  mano: 0.1
  regu: 1.0e-4
  off_surface: 0.1
  igr: 1.0
  template: 1.0                # E_template, f on the template surface (not a paper term; 0 = off, README)
correspondence:                # E_mano: registration vertices (ablation=mano_plus: x10 barycentric)
  _target_: phrit.training.objectives.vertex_correspondences
  _partial_: true
sampling:
  cap: 128                     # surface points per part per scan and step
  mano_cap: 48                 # correspondences per part per scan and step
  num_off: 2048                # canonical off-surface points per step (E_O, E_IGR)
  near_std: 0.005              # metres, jitter of the near-surface E_IGR points
  alpha: 1000.0                # 1/metres, E_O: SIREN's 100 per unit of RefNet's 0.1 m (README)
  part_weighting: area         # area | uniform: capped parts' points weighted by their area share
  length_unit: 0.1             # metres: E_SDF, E_cycle, E_mano are measured in this unit
  pool_size: 100000
  domain_radius: 0.01          # metres, Ω0 (E_O is over the box minus Ω0)
  num_template: 1024           # template surface points per step of E_template (when weighted)
optimizer:                     # Adam, lr halved at 25 % and 50 % of training (paper)
  lr: 5.0e-4
  milestones: [0.25, 0.5]
  gamma: 0.5
validation:
  resolution: 64               # marching cubes of the canonical mesh at validation
evaluation:
  resolution: 128              # canonical mesh of the test-time layer
  max_parts: 4                 # parts blended per vertex by the test-time layer (1: no blend)
  fit_steps: 200               # γ fitting of unseen test scans (network frozen)
  fit_lr: 0.01
  fit_regu: 1.0e-3
  keypoint_fit:                # test scans also fitted keypoints + γ (phrit.fitting.scan; null = off)
    steps: 100
    fit_resolution: 64
warmup:                        # RefNet fitted to the template before joint training (0 = none)
  steps: 600
  lr: 2.0e-3
  final_lr_fraction: 0.05      # exponential decay to 5 % (a constant lr oscillates ~1 mm)
  num_points: 4096
  alpha: ${..sampling.alpha}
  length_unit: ${..sampling.length_unit}
