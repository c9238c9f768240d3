# The TASRP cell of calibration-fidelity.yaml on its own (issue 30, "TASRP first"): the same
# run (same config, so the same config hash) for a device command too short for all five.
# Run it with the full grid's state name so that the full grid reuses it:
#   bash scripts/device_run.sh experiments/calibration/fidelity-tasrp.yaml 200 1 1 calibration-fidelity
name: calibration-fidelity-tasrp
description: Issue 30 calibration, TASRP only, 5e7 transitions, validation protocol
grid:
  algorithm: [tasrp]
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
