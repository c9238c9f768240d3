# TASRP at the paper's budget of 4.096e8 transitions spread over 16,384 envs instead of
# 1,024 (SPEC §8's second target: <= 2 minutes on one H100). Fewer, larger iterations than
# the paper's (1,041 of 393,216 transitions, not 16,667 of 24,576): a throughput
# configuration, reported apart from the paper-main comparison.
name: paper-tasrp-16k
description: TASRP seed 0, paper budget at 16,384 envs (first GPU run)
base:
  train:
    num_envs: 16384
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
