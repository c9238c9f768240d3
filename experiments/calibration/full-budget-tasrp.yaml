# A diagnostic at the paper's whole budget, after the second calibration (docs/training.md
# "The second calibration's result"): at 12 % of the budget every TASRP run's lambda_c sits
# at its cap, because its finished episodes' mean cost (EpCost) is above C = 0.25 (last values 0.64-0.68),
# and the paper's own TASRP reaches its low obstacle-crash plateau (0.12-0.16) only after
# 2.5e5 of its 4e5 steps (its Figure 4a). This asks, on the validation protocol, whether
# lambda_c comes off the cap once the policy's failures fall below the budget, and what the
# cost term does by then (TASRP against its no-cost ablation, one batch of two). Its runs
# are not paper cells (those use the test protocol) and go to registry/calibration.db.
name: calibration-full-budget-tasrp
description: TASRP and its no-cost ablation at the paper's budget, validation protocol
grid:
  algorithm: [tasrp, tasrp-no-cost]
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
