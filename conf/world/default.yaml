# The default open hand world: small enough for CI and a laptop (`make data`, a few minutes).
name: default
out_dir: ${hydra:runtime.cwd}/data/world
seed: 0
refine_iterations: 2          # Loop steps: 2 -> 18,514 vertices per true hand
threads: 2                    # torch and BLAS threads of the build, on any machine: the world is
                              # bitwise the same only at one thread count (generate.pinned_threads)
identity:                     # uniform ranges of the identity factors (see phrit.world.true_hand)
  scale: [0.88, 1.12]
  palm_width: [0.9, 1.1]
  palm_thickness: [0.85, 1.15]
  finger_length: [0.9, 1.1]
  segment_jitter: 0.04
  girth: [0.85, 1.18]
  taper: [-0.15, 0.15]
  relief: [0.6, 1.4]
  ellipticity: [0.9, 1.1]       # finger cross-section, lateral vs palmar-dorsal (area kept)
  knuckle: [0.0, 0.15]        # extra girth at the joints
  fat_rms: 0.001              # metres, the subject's soft-tissue thickness field (palmar)
  fat_length: 0.01
  compliance: [0.75, 1.25]    # the subject's factor on all pose-dependent soft tissue
  nail: [0.9, 1.1]            # nail plate size (only with tissue.nail_height > 0)
tissue:                       # pose-dependent soft tissue: SoftTissue defaults, except
  contact_cap: 0.003          # self-contact: each side flattens by at most 3 mm (phrit.world.contact)
  nail_height: 0.0            # fine detail off (nails, their folds, dorsal wrinkles): the world
                              # is frozen without it (audit.candidates)
  nail_fold_depth: 0.0
  wrinkle_depth: 0.0
poses:                        # the pose sampler (phrit.world.poses)
  max_overlap: 0.006          # metres: undo digits passing through each other deeper than
                              # 2 x contact_cap (phrit.world.collision); null: no test
model_fit:                    # the MANO-format model (as MANO was fitted to scans)
  template_vertices: 778      # its own quadric-decimated template (null: the 1,159-vertex one)
  identities: 24              # subjects of the shape space; the first train_subjects are scanned
  poses_per_identity: 10
  num_betas: 10
  ridge: 1.0e-4
  registration_iters: 60
scans:                        # MANO-scan layout: train = subjects x poses, test = unseen x unseen
  train_subjects: 6
  train_poses: 6
  test_subjects: 4
  test_poses_per_subject: 2
  extra_train_subjects: 0     # the scaling study's worlds (conf/world/scaling_*.yaml): more
  extra_train_poses: 0        # training subjects / poses, drawn apart so the test scans stay
  global_rotation: true
  transl_std: 0.02
  # the scanner (phrit.world.scanner): cameras around the hand, occlusion holes, noise along
  # the viewing ray, a wrist cut varying per scan, PCA normals; cameras 0 = the whole surface
  cameras: 5
  camera_distance: 0.5        # metres from the hand's centre
  max_incidence_deg: 80.0     # surfaces seen more obliquely are lost
  visibility_tol: 0.0003
  noise_std: 0.0003           # metres, Gaussian along the viewing ray (3dMD-class: 0.1-0.3 mm)
  crop_mm: [-10.0, 0.0]       # wrist cut from the wrist joint along the hand (null: no cut)
  normal_neighbours: 10
registration:                 # scan registrations (phrit.world.registration)
  source: scan                # scan: point-to-surface from perturbed landmarks; truth: ideal
  landmark_std: 0.005         # metres, noise of the starting landmarks (3-5 mm)
  rounds: 6
  iters: 4
  num_points: 2000
  trim: 0.005
  model_weight: 0.5
  tangential: 0.1             # point-to-point share beside point-to-plane
  landmark_weight: 0.01
  landmark_iters: 20
  pose_prior: 0.003           # x the Mahalanobis distance to the fitted poses' Gaussian
  betas_prior: 0.03
  batch: 8
yt3d:                         # skeleton sequences in the YT3D json layout
  train_sequences: 2
  test_sequences: 2
  frames: 6
freihand:                     # FreiHAND-layout samples (phrit.world.generate; images: below)
  training: 800
  evaluation: 200
  refine_iterations: 1        # their true hands: Loop x1 (4,630 vertices; images only)
  left_share: 0.5             # mirrored into left hands (_is_left.json), evenly spread
  image_size: 224             # K of the annotations written without images
  focal: 480.0
images:                       # rendered image sets (phrit.world.images)
  enabled: true
  renderer: auto              # gl (moderngl, EGL) | ray (trimesh + embreex) | auto
  samples: 4                  # GL multisampling (ray caster: rays per pixel side)
  workers: 2                  # rendering processes (spawned, one EGL context each)
  freihand:                   # images of world.freihand's samples
    image_size: 128           # crop side (px); each sample's K is chosen for it
    versions: [gs, hom, sample, auto]   # training images per sample, FreiHAND's versions
    fill: [0.55, 0.85]        # the hand's bounding box / crop side
    shift: 0.06               # crop-centre offset, fraction of the crop
    jpeg_quality: [55, 95]
  dhm:                        # one identity, a dome of fixed cameras, split by pose
    enabled: true
    refine_iterations: 1      # the subject's true hand: Loop x1 (4,630 vertices)
    train_poses: 24
    test_poses: 8
    frames_per_pose: 3
    cameras: 6
    width: 192
    height: 144
    distance: 0.6
    scan_stride: 1            # every true-surface vertex as the 3D reconstruction
    effects: 0.2
    jpeg_quality: [85, 95]
audit:                        # phrit.world.audit (make audit-world)
  train_samples: 12           # training scans audited (evenly spaced); all test scans are
  ablation_overrides: [scans.train_subjects=1, scans.train_poses=1]  # ablation worlds' size
  elements:                   # each element of the world -> the overrides that switch it off
    model_template: [model_fit.template_vertices=null]
    scan_registration: [registration.source=truth]
    occlusion: [scans.cameras=0]
    ray_noise: [scans.noise_std=0.0]
    wrist_cut: [scans.crop_mm=null]
    soft_tissue: [tissue.bulge=0.0, tissue.crease=0.0, tissue.knuckle=0.0]
    skin_relief: [tissue.relief_depth=0.0]
    palm_arch: [tissue.arch_ring_deg=0.0, tissue.arch_pinky_deg=0.0]
    thenar_bulge: [tissue.thenar=0.0]
    rich_identity: ["identity.ellipticity=[1.0, 1.0]", "identity.knuckle=[0.0, 0.0]",
                    identity.fat_rms=0.0]
    compliance: ["identity.compliance=[1.0, 1.0]"]
    self_contact: [tissue.contact_cap=0.0]
    collision_free: [poses.max_overlap=null]   # the thumb stops at contact
  candidates:                 # elements not in the frozen world -> the overrides that switch it on
                              # (self-contact and collision_free were, until the 2026-12-23 refreeze)
    fine_refinement: [refine_iterations=3]   # Loop x3 true hands (~0.8 mm edges)
    fine_detail: [refine_iterations=3, tissue.nail_height=0.0005, tissue.nail_fold_depth=0.0003,
                  tissue.wrinkle_depth=0.0003]
  sensitivity:                # settings no published statistic fixes -> a variation of each;
                              # not a calibration (the rows say how far the targets move)
    wrist_cut_0_to_10mm_distal: ["scans.crop_mm=[0.0, 10.0]"]    # default: -10..0 mm
    wrist_cut_10_to_20mm_distal: ["scans.crop_mm=[10.0, 20.0]"]  # into the heel of the palm
    cameras_3: [scans.cameras=3]                                 # default: 5
    cameras_16: [scans.cameras=16]    # the MPI 3dMD hand scanner's 16 camera units
    grazing_70deg: [scans.max_incidence_deg=70.0]                # default: 80
