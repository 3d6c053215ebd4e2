# @package _global_
# The paper's E_cycle, ‖g_p(g_p⁻¹(x)) − x‖ with each point's own part p (phrit.training.objectives), instead
# of the default cycle through the layer's blend of the parts (task.cycle: blend).
task:
  cycle: part
