# Calibration probe (issue 7; docs/training.md "Calibration"): the paper's TASRP config at
# 1,024 envs on a small budget (5e7 transitions, about 70 s of H100 training) with the
# shaped part of the safety cost weighted by 0.1. The question: does the batch cost-to-go
# come under C = 0.25, so that lambda_c leaves its cap, and does success then rise?
# Run all three files in one device command (docs/training.md gives the call).
name: calibration-shaping-0.1
description: Cost-shaping weight 0.1, 5e7 transitions, 1,024 envs
base:
  env:
    cost_shaping_weight: 0.1
grid:
  algorithm: [tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 50000000
