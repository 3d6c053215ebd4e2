# @package task.head
# MANO*: 6D rotations + betas from [pooled features, pose-stage keypoints] into the
# MANO-format LBS layer (phrit.nets.image_heads.ManoHead).
label: MANO*
builder: phrit.tasks.image_recon.mano_head
vertex_loss: l1
args:
  hidden: 256
  num_betas: 10
