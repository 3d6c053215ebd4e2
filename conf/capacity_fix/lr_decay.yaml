# @package _global_
# The learning rate decayed to 1 % by the end (x0.2 at 25 %, 50 % and 75 % of training, from
# 5e-4 to 4e-6) instead of the paper's halving at 25 % and 50 % (to 1.25e-4).
task:
  optimizer:
    milestones: [0.25, 0.5, 0.75]
    gamma: 0.2
