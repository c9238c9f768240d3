# Issue 31, "A faster update", second precision comparison: TASRP seeds 3-5 at both dtypes,
# added because seeds 0-2 (precision-float32.yaml / precision-bfloat16.yaml) held only 9 of
# the 12 TASRP comparisons. The rule is the first one's, fixed before these runs: Welch
# |t| <= 2 between the dtypes' means over seeds 0-5, for each scenario and metric; bfloat16
# is adopted only if all 12 hold (docs/training.md "Precision"). Both files train in one
# device command, so the card, commit and code are the same for the two dtypes.
name: calibration-precision-2-bfloat16
description: TASRP at 12 % of the budget, seeds 3-5, compute dtype bfloat16
base:
  train:
    compute_dtype: bfloat16
grid:
  algorithm: [tasrp]
  scenario: [mixed]
  noise: [clean]
  seed: [3, 4, 5]
eval:
  protocol: validation
  scenarios: [random, blocking, gate]
  rounds: 2
  instances: 512
budget:
  total_env_steps: 50000000
