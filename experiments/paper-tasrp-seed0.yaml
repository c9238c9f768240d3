# The first paper-budget run (issue 3): TASRP seed 0 of paper-main, alone. Its config is
# paper-main's TASRP seed-0 cell exactly (same hash), so paper-main later finds it done.
name: paper-tasrp-seed0
description: TASRP seed 0 at the paper's budget (first GPU run)
# Cost shaping fixed once for every algorithm by the calibration probe (docs/training.md
# "Calibration"): the shaped part of the safety cost weighted by 0.25.
base:
  env:
    cost_shaping_weight: 0.25
grid:
  algorithm: [tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  scenarios: [random, blocking, gate]
  rounds: 10
  instances: 512
budget:
  total_env_steps: 409600000
