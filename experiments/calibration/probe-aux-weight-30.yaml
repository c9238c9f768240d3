# Issue 30, calibration probe (docs/training.md "What the teacher's loss weighs"): TASRP under
# today's defaults with lambda_aux (Eq. 29) = 30 instead of Table 5's 0.30. A diagnostic, not
# a setting: Table 5's weight stays. On this CPU the teacher's gradient on the safety head
# was 1/6-1/8 of the reward surrogate's and about 1/250 of it on the shared encoder over the
# first 100 iterations of a 256-env run, and the trained policy of run 17 predicts its
# teacher worse than zero does (mean squared error 0.0082 against 0.0077). The question,
# fixed before the runs: with the teacher's gradient raised 10x and 100x, does the residual
# follow its teacher (L_aux / lambda_aux below the teacher's mean square), does the gate stay
# open, and does TASRP move towards issue 30's targets (success >= 0.75 / 0.71 / 0.68,
# obstacle crashes < 0.32 / 0.35 / 0.40), as the gate probe's teacher variant suggests?
# Trained with probe-aux-weight-3.yaml and probe-aux-weight-30.yaml in one device command.
name: calibration-probe-aux-weight-30
description: TASRP at 12 % of the budget, seeds 0-2, lambda_aux = 30 (Table 5 gives 0.30)
base:
  tasrp:
    aux_weight: 30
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
