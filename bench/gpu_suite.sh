#!/usr/bin/env bash
# The GPU benchmark suite in one device command (issues 2 and 3): what is not measured yet,
# most important first, inside a total of BUDGET seconds (default 540). Each piece gets what
# is left of the budget (at most its own cap) and writes its JSON after every size, so a
# cut piece keeps what it measured.
#   TASRP_COMMIT=<sha> bash scripts/gpu.sh bash bench/gpu_suite.sh [BUDGET]
# then here: tar xzf <files_at>/bench-results.tar.gz -C bench/results && python -m bench.record ...
set -uo pipefail
cd "$(dirname "$0")/.."
deadline=$(( $(date +%s) + ${1:-540} ))
piece() {  # piece CAP command...: run with timeout min(CAP, seconds left); skip if < 20 s
  local cap=$1; shift
  local left=$(( deadline - $(date +%s) ))
  (( left < cap )) && cap=$left
  if (( cap < 20 )); then echo "skipped (budget spent): $*"; return; fi
  echo "== $* (at most ${cap} s)"
  timeout "$cap" "$@"
}
train=(python3 -m bench.train_throughput --chunk 43 --repeats 2)
# Measured on the H100 on 2026-12-14 (docs/BENCHMARKS.md): the env at 1,024 and 16,384 envs,
# TASRP at 1,024 (with ceiling) and 16,384, the five algorithms at 1,024. Still missing, in
# the order below: the reset-slot sweep and 65,536 envs, TASRP at 4,096 and with three
# vmapped seeds, MAPPO at 4,096 and 16,384, TASRP's ceiling at 16,384.
# Issue 2 first: where the env step's time goes beside the bare MJX step (transition,
# compacted reset round, observation, actions; bench/env_throughput.py's docstring). Each
# size is written when done, so a cut 16,384 still leaves the 1,024 row.
piece 120 python3 -m bench.env_throughput --envs 1024 16384 --repeats 3 --breakdown \
  --name env_breakdown_gpu
piece 150 python3 -m bench.env_throughput --envs 16384 65536 --repeats 3 \
  --reset-slots 0 256 1024 --name env_throughput_slots_gpu
piece 90 "${train[@]}" --algorithm tasrp --num-envs 4096 --name train_throughput_tasrp_4096_gpu
piece 70 "${train[@]}" --algorithm tasrp --num-envs 1024 --seeds 3 --no-ceiling \
  --name train_throughput_tasrp_3seeds_gpu
piece 90 "${train[@]}" --algorithm mappo --num-envs 4096 16384 --no-ceiling \
  --name train_throughput_mappo_larger_gpu
piece 120 "${train[@]}" --algorithm tasrp --num-envs 16384 --chunk 10 \
  --name train_throughput_tasrp_16k_ceiling_gpu
# One file back instead of eight (the device tool returns at most 8 per command).
(cd "$OUT" && tar czf bench-results.tar.gz ./*.json && rm ./*.json && tar tzvf bench-results.tar.gz)
