# @package _global_
# Balance of the terms: E_mano weighted 1 instead of the paper's 0.1 (on top of the default). E_mano is what ties the
# canonical space to the template (g⁻¹ of a registration vertex = its template vertex); at 0.1
# the canonical surface drifts ~0.5 mm outwards over the palm during joint training.
tag: fidelity_mano_x10
task:
  weights:
    mano: 1.0
