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
# Measured so far (docs/BENCHMARKS.md): on the H100 (2026-12-14) the env at 1,024 and 16,384
# envs, TASRP at 1,024 (with ceiling) and 16,384, the five algorithms at 1,024; on an H200
# (2026-12-15) the env breakdown at 1,024, the reset-slot sweep at 16,384, TASRP with three
# vmapped seeds, MAPPO at 4,096. Still missing, in the order below (each piece's cap now
# leaves room for its compile, which the last suite's caps did not); the first three are
# rows the issues name, the rest diagnostics:
# Issue 2: the env at 4,096 and 65,536 envs, the sizes the issue names that have no GPU row.
piece 150 python3 -m bench.env_throughput --envs 4096 65536 --repeats 2 \
  --name env_throughput_sizes_gpu
# Issue 3: TASRP at 4,096 envs with its ceiling (the last cap, 90 s, wrote nothing).
piece 150 "${train[@]}" --algorithm tasrp --num-envs 4096 --chunk 20 \
  --name train_throughput_tasrp_4096_gpu
piece 100 "${train[@]}" --algorithm mappo --num-envs 16384 --chunk 10 --no-ceiling \
  --name train_throughput_mappo_16k_gpu
# Issue 2: whether 1,024 envs gain from fewer reset rounds as 16,384 did (slots 0 = 32).
piece 90 python3 -m bench.env_throughput --envs 1024 --repeats 3 --reset-slots 0 64 128 \
  --name env_throughput_slots_1024_gpu
piece 100 python3 -m bench.env_throughput --envs 16384 --repeats 3 --breakdown \
  --name env_breakdown_16k_gpu
piece 120 "${train[@]}" --algorithm tasrp --num-envs 16384 --chunk 10 \
  --name train_throughput_tasrp_16k_ceiling_gpu
# One file back instead of eight (the device tool returns at most 8 per command).
(cd "$OUT" && tar czf bench-results.tar.gz ./*.json && rm ./*.json && tar tzvf bench-results.tar.gz)
