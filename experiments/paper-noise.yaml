# Paper Table 9: clean vs noisy observations (section 5.1.4) for TASRP, MAPPO and HAPPO.
# The clean cells are the same runs as in paper-main (same config, same hash): they are
# trained once and belong to both experiments.
name: paper-noise
description: Clean vs noisy observations (Table 9)
# Cost shaping fixed once for every algorithm by the calibration probe (docs/training.md
# "Calibration"): the shaped part of the safety cost weighted by 0.25.
base:
  env:
    cost_shaping_weight: 0.25
grid:
  algorithm: [tasrp, mappo, happo]
  scenario: [mixed]
  noise: [clean, noisy]
  seed: [0, 1, 2]
eval:
  scenarios: [random, blocking, gate]
  rounds: 10
  instances: 512
budget:
  total_env_steps: 409600000
