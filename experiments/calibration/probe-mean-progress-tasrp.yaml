# Issue 30, calibration probe (docs/training.md "Mean team progress"): tasrp under today's
# defaults with env.team_progress_measure: mean. The team progress term pays both UAVs the
# mean of their own approaches instead of the nearer pursuer's alone, so the farther UAV's
# samples carry a task signal again; the reward stays one shared team term, and proximity,
# capture, separation and crash are unchanged. Evidence before it: per-agent task terms gave
# MAPPO +6.95 against +1.28 in the CPU learning test ("MAPPO's gain, separated"), and issue
# 7's run 5 (per-agent terms) reached 0.70 training success with 0.38 obstacle crashes at
# this budget. The question, fixed before the runs: against the same algorithm's seeds at
# the default (TASRP seeds 0-5: success 0.677 / 0.664 / 0.570, obstacle 0.505 / 0.533 /
# 0.565), does the mean progress raise success and cut obstacle crashes, and does it bring
# back inter-UAV collisions? Trained with the other algorithm's file in one device command.
name: calibration-probe-mean-progress-tasrp
description: tasrp at 12 % of the budget, seeds 0-2, team progress as the mean of both UAVs' approaches
base:
  env:
    team_progress_measure: mean
grid:
  algorithm: [tasrp]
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
