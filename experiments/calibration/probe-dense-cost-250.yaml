# Issue 30, calibration probe (docs/training.md "A dense cost"): TASRP under today's
# defaults with the shaped part of the per-step cost weighted by w = 250, i.e. 0.25 s_t a step
# (w / N with N = 1,000). Issue 7's run 5, the only TASRP at 12 % of the budget that met the
# obstacle-crash targets (0.32 / 0.35 / 0.40 on test episodes), paid 0.25 s_t a step; the
# default w = 1 pays 0.001 s_t, so its cost critic sees almost only failures. The question,
# fixed before the runs: does a denser cost take TASRP's obstacle crashes (0.50 / 0.53 /
# 0.57 over six seeds at w = 1) towards run 5's, at what success, and where is lambda_c?
# Trained with probe-dense-cost-25.yaml and probe-dense-cost-250.yaml in one device command.
name: calibration-probe-dense-cost-250
description: TASRP at 12 % of the budget, seeds 0-2, cost-shaping weight 250 (0.25 s_t a step)
base:
  env:
    cost_shaping_weight: 250
grid:
  algorithm: [tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [0, 1, 2]
eval:
  protocol: validation
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 50000000
