# Issue 30, "A calibration table ... for all five algorithms with the fixed settings": the
# five methods at today's defaults (docs/training.md "Calibration (issue 30)"), seeds 0-2,
# the paper's 1,024 envs, 12 % of its budget (5e7 transitions), evaluated on the VALIDATION
# protocol, whose episodes are disjoint from the test episodes of Tables 6-10. Rounds:
# 2 x 512 instances per scenario (1,024 episodes resolve a 0.5 % collision share).
# MAPPO's and TASRP's cells are already in registry/calibration.db under these config
# hashes (runs 20, 25, 26 and 17, 21, 27, experiment calibration-precision-float32), so a
# local `tasrp run ... --db registry/calibration.db` queues only the nine HAPPO, HATRPO and
# MACPO runs. A device slice, whose database starts empty, trains those nine from
# experiments/calibration/defaults-ha.yaml (the same cells). `tasrp report --table
# calibration` names this file for the cells it misses. (experiments/calibration/
# fidelity.yaml is the first calibration as it ran, with the agent id off.)
name: calibration-defaults
description: The five methods at today's defaults, seeds 0-2, 12 % of the budget, validation protocol
grid:
  algorithm: [mappo, happo, hatrpo, macpo, tasrp]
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
