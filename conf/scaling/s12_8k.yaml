# @package _global_
# Scaling study point s12_8k (`make scaling`, docs/scaling.md): 12 training subjects x 6 poses (conf/world/scaling_s12.yaml), 8,000 steps.
tag: scaling_s12_8k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world-scaling_s12
trainer:
  max_steps: 8000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
