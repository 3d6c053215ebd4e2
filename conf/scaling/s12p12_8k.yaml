# @package _global_
# Scaling study point s12p12_8k (`make scaling`, docs/scaling.md): 12 training subjects x 12 poses (conf/world/scaling_s12_p12.yaml), 8,000 steps: as many scans as s24_8k, spread over poses.
tag: scaling_s12p12_8k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world-scaling_s12_p12
trainer:
  max_steps: 8000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
