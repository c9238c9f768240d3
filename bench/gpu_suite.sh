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
# Measured so far (docs/BENCHMARKS.md): on H100s the env at 1,024, 4,096, 16,384 and 65,536
# envs and the 1,024-env slot sweep, TASRP at 1,024 (with ceiling), 4,096 (with ceiling)
# and 16,384, MAPPO at 1,024 and 16,384, the other algorithms at 1,024; on an H200 the env
# breakdown at 1,024, the slot sweep at 16,384, TASRP with three vmapped seeds, MAPPO at
# 4,096. Still missing, in the order below: the rows issue 3 asks on the H100 that only an
# H200 gave (MAPPO at 4,096 envs; three vmapped seeds of TASRP and of MAPPO), then
# diagnostics.
piece 100 "${train[@]}" --algorithm mappo --num-envs 4096 --chunk 20 --no-ceiling \
  --name train_throughput_mappo_4096_gpu
piece 100 "${train[@]}" --algorithm tasrp --num-envs 1024 --seeds 3 --no-ceiling \
  --name train_throughput_tasrp_3seeds_h100
piece 90 "${train[@]}" --algorithm mappo --num-envs 1024 --seeds 3 --no-ceiling \
  --name train_throughput_mappo_3seeds_gpu
# Issue 2: where the 16,384-env step's time goes (only the 1,024 breakdown exists).
piece 100 python3 -m bench.env_throughput --envs 16384 --repeats 3 --breakdown \
  --name env_breakdown_16k_gpu
piece 120 "${train[@]}" --algorithm tasrp --num-envs 16384 --chunk 10 \
  --name train_throughput_tasrp_16k_ceiling_gpu
# One file back instead of eight (the device tool returns at most 8 per command).
(cd "$OUT" && tar czf bench-results.tar.gz ./*.json && rm ./*.json && tar tzvf bench-results.tar.gz)
