# Issue 30, calibration probe (docs/training.md "A KL-adaptive learning rate"): TASRP under
# today's defaults with skrl's KLAdaptiveLR (train.lr_schedule kl_adaptive, kl_threshold
# 0.016) instead of Table 5's fixed 2e-4. IsaacLab's skrl agent configs, the quadcopter's
# single-agent PPO and the multi-agent MAPPO ones alike, start from the listed rate and
# adapt it to the KL after every epoch; skrl's own PPO default holds it fixed, which the
# project followed so far. At the fixed rate TASRP's mean KL is 0.005-0.009, under the
# scheduler's lower edge (0.008), so the scheduler would raise the rate. The question, fixed
# before the run: where does the rate settle, and does TASRP at 12 % of the budget move
# towards issue 30's targets (success >= 0.75 / 0.71 / 0.68, obstacle crashes < 0.32 /
# 0.35 / 0.40) beyond its six-seed spread at the fixed rate (success 0.615-0.703 random)?
# MAPPO beside it: a schedule is a shared setting, so the baseline must be seen under it too
# (MAPPO's three seeds at the fixed rate: runs 20, 25, 26). Not yet run: the device start
# failed on 2026-12-25 with too little time left for another.
name: calibration-probe-kl-adaptive
description: TASRP and MAPPO at 12 % of the budget, seeds 0-2, skrl's KLAdaptiveLR (kl_threshold 0.016)
base:
  train:
    lr_schedule: kl_adaptive
grid:
  algorithm: [tasrp, mappo]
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
