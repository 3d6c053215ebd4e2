# @package task.head
# Ours-low: skeleton offsets from the template skeleton + γ (two-layer MLPs) into the frozen
# PHRIT layer at the MANO-format template's vertices; per-vertex loss.
label: Ours-low
builder: phrit.tasks.image_recon.phrit_head
vertex_loss: l1
args:
  hidden: 256
  mesh: template
