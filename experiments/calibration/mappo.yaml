# Calibration probe (issue 7; docs/training.md "Calibration"): MAPPO, which ignores the
# cost, at the paper's 1,024 envs on the probe's small budget (5e7 transitions). The
# reward-only reference: does the task reward alone teach pursuit at this budget?
# TASRP at cost-shaping weight 1.0 is not re-probed: the paper-budget run at 16,384 envs
# already showed lambda_c pinned at its cap with that weight.
name: calibration-mappo
description: MAPPO reward-only reference, 5e7 transitions, 1,024 envs
grid:
  algorithm: [mappo]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 50000000
