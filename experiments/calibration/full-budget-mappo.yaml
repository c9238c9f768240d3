# The baseline beside experiments/calibration/full-budget-tasrp.yaml: MAPPO under today's
# defaults (agent id on, no forfeit) at the paper's whole budget, on the validation protocol,
# so that TASRP's full-budget result has a same-budget, same-settings reference before the
# comparison grid. Not a paper cell (those use the test protocol); goes to registry/calibration.db.
name: calibration-full-budget-mappo
description: MAPPO at the paper's budget, validation protocol, beside full-budget-tasrp
grid:
  algorithm: [mappo]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  protocol: validation
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 409600000
