#!/usr/bin/env bash
# The GPU benchmark suite in one device command (issues 2, 3, 4), most important first,
# inside a total of BUDGET seconds (default 540): TASRP training throughput at 1,024 and
# 16,384 envs with its ceiling (env alone, update alone); the environment against bare MJX;
# MAPPO; HAPPO, HATRPO, MACPO at the paper's 1,024 envs (Table 8); three vmapped TASRP
# seeds. Each piece gets what is left of the budget (at most its own cap) and writes its
# JSON after every size, so a cut piece keeps what it measured.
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
piece 150 "${train[@]}" --algorithm tasrp --num-envs 1024 16384 --name train_throughput_tasrp_gpu
piece 120 python3 -m bench.env_throughput --envs 1024 16384 65536 --repeats 3 \
  --reset-slots 0 256 --name env_throughput_gpu
piece 80 "${train[@]}" --algorithm mappo --num-envs 1024 16384 --no-ceiling --name train_throughput_mappo_gpu
for algo in happo hatrpo macpo; do
  piece 60 "${train[@]}" --algorithm "$algo" --num-envs 1024 --no-ceiling --name "train_throughput_${algo}_gpu"
done
piece 60 "${train[@]}" --algorithm tasrp --num-envs 1024 --seeds 3 --no-ceiling \
  --name train_throughput_tasrp_3seeds_gpu
# One file back instead of seven (the device tool returns at most 8 per command).
(cd "$OUT" && tar czf bench-results.tar.gz ./*.json && rm ./*.json && tar tzvf bench-results.tar.gz)
