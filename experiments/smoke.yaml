# CI smoke grid: the smallest grid that still trains, evaluates and reports end to end.
# 16 envs x rollout 24 = 384 transitions per iteration; 3 iterations; 50-action episodes.
name: smoke
description: Tiniest end-to-end check (CI, CPU, seconds per run)
base:
  env:
    episode_actions: 50
  train:
    num_envs: 16
    num_minibatches: 4
    update_epochs: 2
    hidden_sizes: [32, 32]
    curve_every_env_steps: 384
grid:
  algorithm: [mappo, tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 8
budget:
  total_env_steps: 1152
max_attempts: 2
