# The default open hand world: small enough for CI and a laptop (`make data`, a few minutes).
name: default
out_dir: ${hydra:runtime.cwd}/data/world
seed: 0
refine_iterations: 2          # Loop steps: 2 -> 18,514 vertices per true hand
identity:                     # uniform ranges of the identity factors (see phrit.world.true_hand)
  scale: [0.88, 1.12]
  palm_width: [0.9, 1.1]
  palm_thickness: [0.85, 1.15]
  finger_length: [0.9, 1.1]
  segment_jitter: 0.04
  girth: [0.85, 1.18]
  taper: [-0.15, 0.15]
  relief: [0.6, 1.4]
tissue: {}                    # pose-dependent soft tissue: SoftTissue defaults
model_fit:                    # the MANO-format model (as MANO was fitted to scans)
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
  global_rotation: true
  transl_std: 0.02
  noise_std: 0.0              # metres, Gaussian along the normal (sensor noise)
  holes: 0                    # holes cut per scan (as a scanner's occlusions)
  hole_radius: 0.006
yt3d:                         # skeleton sequences in the YT3D json layout
  train_sequences: 2
  test_sequences: 2
  frames: 6
freihand:                     # FreiHAND-layout annotations (no images yet)
  training: 16
  evaluation: 8
  image_size: 224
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
    train_poses: 10
    test_poses: 4
    frames_per_pose: 2
    cameras: 6
    width: 192
    height: 144
    distance: 0.6
    scan_stride: 3            # every 3rd true-surface vertex as the 3D reconstruction
    effects: 0.2
    jpeg_quality: [85, 95]
