#!/usr/bin/env bash
# The GPU benchmark suite in one device command (issues 2, 3, 4): environment step rate
# against bare MJX, then training throughput per algorithm. Each piece has its own time
# limit so one slow compile cannot eat the whole 10-minute command.
#   TASRP_COMMIT=<sha> bash scripts/gpu.sh bash bench/gpu_suite.sh [algorithms...]
set -uo pipefail
cd "$(dirname "$0")/.."
ALGOS=("${@:-tasrp mappo}")
timeout 150 python3 -m bench.env_throughput --envs 1024 4096 16384 65536 --repeats 5 \
  --name env_throughput_gpu
for algo in ${ALGOS[*]}; do
  timeout 150 python3 -m bench.train_throughput --algorithm "$algo" --num-envs 1024 4096 16384 \
    --chunk 10 --repeats 3 --name "train_throughput_${algo}_gpu"
done
timeout 100 python3 -m bench.train_throughput --algorithm tasrp --num-envs 1024 --seeds 3 \
  --chunk 10 --repeats 3 --name train_throughput_tasrp_3seeds_gpu
ls -la "$OUT"
