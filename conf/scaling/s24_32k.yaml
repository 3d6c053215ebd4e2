# @package _global_
# Scaling study point s24_32k (`make scaling`, docs/scaling.md): 24 training subjects x 6 poses, 32,000 steps (about 4 h on 2 CPU cores).
tag: scaling_s24_32k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world-scaling_s24
trainer:
  max_steps: 32000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
