# @package _global_
# Scaling study point s24_2k (`make scaling`, docs/scaling.md): 24 training subjects x 6 poses (conf/world/scaling_s24.yaml), 2,000 steps (the default budget: against s6_2k, the data alone).
tag: scaling_s24_2k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world-scaling_s24
trainer:
  max_steps: 2000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
