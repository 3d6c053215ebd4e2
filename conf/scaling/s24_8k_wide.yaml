# @package _global_
# Scaling study point s24_8k_wide (`make scaling`, docs/scaling.md): 24 training subjects x 6 poses, 8,000 steps, with the paper's network widths (conf/size_task/hand_model_paper.yaml: RefNet 256 x 8, skip at 4; DeformNets 128), the CPU sample counts.
tag: scaling_s24_8k_wide
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world-scaling_s24
trainer:
  max_steps: 8000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
  network:
    refnet:
      hidden: 256
      layers: 8
      skip_in: [4]
    deformnet:
      hidden: 128
