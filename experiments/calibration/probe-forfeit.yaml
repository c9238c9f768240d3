# Diagnostic probe after the second calibration (docs/training.md "The second calibration"):
# TASRP fell from 0.51-0.57 success (first calibration) to 0.07-0.10 with both switches while
# MAPPO rose to 0.62-0.73, and its lambda_c sat at the cap 10 from about 9 M transitions.
# The four probes take the two switches and the cost term apart, one TASRP run each; they
# are diagnostics, not a setting: fidelity-2.yaml but for what this file's base says.
name: calibration-probe-forfeit
description: TASRP with the progress forfeit only
base:
  env:
    failure_forfeits_progress: true
  train:
    actor_agent_id: false  # as it ran (the id became the default afterwards)
grid:
  algorithm: [tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  protocol: validation
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 50000000
