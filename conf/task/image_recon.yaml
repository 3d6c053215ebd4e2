# Hand reconstruction from images (phrit.tasks.image_recon): backbone + I2L pose stage + head.
# Groups (chosen by the exps, conf/exp/freihand_<head>.yaml, dhm_<head>.yaml; override with
# backbone=resnet18|resnet34|resnet50, head=mano|phrit_low|phrit_high|lixel_mesh):
# task.backbone, task.head.
_target_: phrit.tasks.image_recon.ImageReconTask
mano_model: ${paths.world}/mano/MANO_RIGHT.pkl   # topology, J_regressor, the MANO head's layer
phrit_checkpoint: null         # the PHRIT heads need one: <run>/checkpoints/last.ckpt
phrit_resolution: 76          # phrit_high: marching cubes of the layer's canonical mesh
crop_size: ${data.crop_size}
pose:
  deconv: [32, 32, 32]         # stride 32 -> 4: heatmaps of crop_size / 4 bins
  depth_bins: 32
  depth_range: 0.2             # metres of the depth heatmap's ±1 around the wrist
  crop_metres: 0.15            # RootNet's prior: metres the crop spans (keypoint boxes of the
                               # world's FreiHAND crops: 0.07-0.17 m, x bbox_scale 1.3)
weights:
  lixel: 10.0                  # lixel units are crop fractions: 0.1 ~ 13 px at 128
  root: 0.1
  keypoints: 1.0
  vertices: 1.0
  gamma: 1.0e-3
  betas: 1.0e-3
losses:
  unit: 0.01                   # metres: the mesh and keypoint terms are in centimetres
  chamfer_points: 2048         # predicted vertices per sample in the Chamfer term (phrit_high)
  depth_points: 1024           # DHM: depth pixels per sample
optimizer:
  lr: 1.0e-3
  milestones: [0.6, 0.85]
  gamma: 0.3
