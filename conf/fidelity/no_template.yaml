# @package _global_
# The paper's seven terms only: no E_template (RefNet's f held on the template surface through
# joint training, on by default). Without it the canonical surface drifts ~0.9 mm inside the
# template on the calibrated world (docs/results/2026-12-18-fidelity-scan-floor-e-template.md).
tag: fidelity_no_template
task:
  weights:
    template: 0.0
