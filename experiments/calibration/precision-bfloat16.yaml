# Issue 31, "A faster update": whether the hidden layers' matmuls and activations may run in
# bfloat16 (train.compute_dtype; parameters, heads, losses and the optimiser stay float32)
# without changing what is learned. precision-float32.yaml and precision-bfloat16.yaml are
# the same grid at the two dtypes: MAPPO and TASRP at the paper's 1,024 envs, 12 % of the
# paper budget (5e7 transitions), seeds 0-2, today's defaults otherwise, evaluated on the
# validation protocol (2 x 512 episodes per scenario). Both train in one device command,
# so the card, commit and code are the same (docs/training.md "Precision").
name: calibration-precision-bfloat16
description: MAPPO and TASRP at 12 % of the budget, seeds 0-2, compute dtype bfloat16
base:
  train:
    compute_dtype: bfloat16
grid:
  algorithm: [mappo, tasrp]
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
