# @package task.head
# I2L-MeshNet: lixel heatmaps per vertex of the MANO-format topology (the reference row).
label: I2L-MeshNet
builder: phrit.tasks.image_recon.lixel_mesh_head
vertex_loss: l1
args: {}
