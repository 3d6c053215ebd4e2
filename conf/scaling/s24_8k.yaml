# @package _global_
# Scaling study point s24_8k (`make scaling`, docs/scaling.md): 24 training subjects x 6 poses (conf/world/scaling_s24.yaml), 8,000 steps.
tag: scaling_s24_8k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world-scaling_s24
trainer:
  max_steps: 8000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
