# The image datamodule (phrit.data.images) of every image head: the world's FreiHAND- or
# DHM-layout images by default; real data with data.root=/path/to/FreiHAND_pub_v2 (or the
# DeepHandMesh root) and data.dataset=freihand|dhm.
_target_: phrit.data.images.ImageDataModule
dataset: freihand            # freihand | dhm
root: ${hydra:runtime.cwd}/data/world/${.dataset}
crop_size: 128               # pixels
bbox_scale: 1.3              # the crop spans the 2D keypoints' bounding box x this
batch_size: 16
num_workers: 0
seed: 0
versions: [gs, hom, sample, auto]   # FreiHAND training versions used (missing ones skipped)
val_samples: 16              # FreiHAND: the last training samples validate (gs only)
subject: 1                   # DHM subject
val_sequences: 1             # DHM: the last training sequences validate
augment:                     # train only
  scale: [0.85, 1.15]
  rotation: 30.0             # degrees, about the optical axis
  shift: 0.08                # of the crop side
  color: 0.25
  flip: 0.5                  # mirrored crops are left hands (is_left)
