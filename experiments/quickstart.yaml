# CPU quickstart: TASRP against MAPPO in a few minutes per run on 2 cores.
# SPEC §9 measures a whole PPO iteration at about 6-7 k env steps/s on the CPU, so
# 128 envs x rollout 24 = 3,072 transitions per iteration and 576 iterations
# (1,769,472 transitions) train in about 5 minutes per run.
name: quickstart
description: TASRP vs MAPPO on the CPU, about 5 minutes of training each
base:
  train:
    num_envs: 128
    curve_every_env_steps: 98304
grid:
  algorithm: [tasrp, mappo]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 32
budget:
  total_env_steps: 1769472
