# @package task.backbone
# I2L-MeshNet's backbone (size=paper sets width 1.0).
depth: 50
width: 0.25
