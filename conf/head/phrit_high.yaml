# @package task.head
# Ours-high: the same into the PHRIT layer at its canonical mesh (marching cubes at
# task.phrit_resolution), Chamfer to the ground truth; scored through the template correspondence.
label: Ours-high
builder: phrit.tasks.image_recon.phrit_head
vertex_loss: chamfer
args:
  hidden: 256
  mesh: canonical
