# Second calibration of issue 30 (docs/training.md "Calibration (issue 30)"): the first
# (fidelity.yaml, 2026-12-22) missed its targets, and its stored policies show why
# (scripts/failure_anatomy.py): 24-62 % of all validation episodes end on an obstacle within
# 2 s, hit at 1.4-3.3 m/s, because the team progress term keeps the distance a dash closed
# when the dash ends in a crash; and the one actor that MAPPO and TASRP share between the
# UAVs flies both as one (within d_min of each other on 18-24 % of steps, against 0-0.1 %
# for the per-agent actors), until they touch. Two switches answer them, for every
# algorithm alike; everything else is fidelity.yaml's: five algorithms, the paper's 1,024
# envs, 5e7 transitions, seed 0, the validation protocol (2 x 512 episodes per scenario).
#   env.failure_forfeits_progress: a failure takes back the progress its episode was paid
#   train.actor_agent_id: a shared actor also reads the agent's one-hot id (EPyMARL's
#     obs_agent_id); the per-agent actors of HAPPO, HATRPO and MACPO do not read it
name: calibration-fidelity-2
description: Issue 30 calibration 2, progress forfeited on failure, agent id in shared actors
base:
  env:
    failure_forfeits_progress: true
  train:
    actor_agent_id: true
grid:
  algorithm: [mappo, happo, hatrpo, macpo, tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [0]
eval:
  protocol: validation
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 50000000
