# @package _global_
# Scaling study point s6_2k (`make scaling`, docs/scaling.md): the default world (6 training subjects x 6 poses), the default budget (2,000 steps of batch 8): `make train EXP=phrit task.cycle=part`.
tag: scaling_s6_2k
data:                           # every point is tested on the default world's test files
  test_root: ${paths.root}/data/world/scans
paths:
  world: ${.root}/data/world
trainer:
  max_steps: 2000
task:
  cycle: part                   # the study runs the paper's E_cycle (docs/scaling.md)
