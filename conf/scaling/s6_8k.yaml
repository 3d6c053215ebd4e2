# @package _global_
# Scaling study point s6_8k (`make scaling`, docs/scaling.md): the default world (6 subjects x 6 poses), 8,000 steps.
tag: scaling_s6_8k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world
trainer:
  max_steps: 8000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
