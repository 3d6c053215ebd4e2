# @package _global_
# The point-cloud benchmark at the paper's scale (size=paper with python -m
# phrit.benchmarks.pointcloud): 50 test scans of the full-size world, 256³ meshes, 300 refinement
# steps, on a GPU. Our choice of sizes (the paper does not give its fitting protocol).
pointcloud:
  scans: 50
  resolution: 256
  fit_resolution: 128
  steps: 300
  igr_steps: 2000
  igr_resolution: 256
  occupancy_resolution: 257
  device: cuda
