# Issue 30, the device slice of experiments/calibration/defaults.yaml: the three
# heterogeneous-agent algorithms at today's defaults, seeds 0-2, 12 % of the budget,
# validation protocol. MAPPO's and TASRP's seeds 0-2 at these defaults are already in
# registry/calibration.db (experiment calibration-precision-float32, same config hashes);
# HAPPO, HATRPO and MACPO were last calibrated at one seed before `train.actor_agent_id`
# existed (runs 7-9, read as off; their per-agent actors do not read it, but their hashes
# differ). The full table: `tasrp report --table calibration --figure diagnostics
# --db registry/calibration.db -e calibration-defaults-ha -e calibration-precision-float32`.
name: calibration-defaults-ha
description: HAPPO, HATRPO and MACPO at today's defaults, seeds 0-2, 12 % of the budget
grid:
  algorithm: [happo, hatrpo, macpo]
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
