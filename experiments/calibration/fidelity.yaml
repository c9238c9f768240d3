# Calibration of issue 30 (docs/evaluation.md "Protocols", docs/reports.md "Calibration"):
# all five algorithms with the fixed settings at the paper's 1,024 envs, 12 % of the paper
# budget (5e7 of 4.096e8 transitions), seed 0, evaluated on the VALIDATION protocol, whose
# episodes are disjoint from the test episodes of Tables 6-10. Every shared setting is
# chosen on this table (`tasrp report --table calibration --figure diagnostics`).
# Rounds: 2 x 512 instances rather than the paper's 10 to save GPU time (five runs'
# evaluation on three scenarios); 1,024 episodes per scenario still resolve a 0.5 %
# collision share (5 episodes) and rate differences of a few hundredths.
name: calibration-fidelity
description: Issue 30 calibration, five algorithms, 5e7 transitions, validation protocol
# It ran before the shared actor read the agent id (the default since the second calibration).
base:
  train:
    actor_agent_id: false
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
