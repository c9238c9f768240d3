#!/usr/bin/env bash
# A short GPU suite for a tight device budget: env vs bare MJX, then TASRP and MAPPO
# training throughput at 1,024 and 16,384 envs.
#   TASRP_COMMIT=<sha> bash scripts/gpu.sh bash bench/gpu_quick.sh
set -uo pipefail
cd "$(dirname "$0")/.."
timeout 120 python3 -m bench.env_throughput --envs 1024 4096 16384 65536 --repeats 3 \
  --name env_throughput_gpu
for algo in tasrp mappo; do
  timeout 110 python3 -m bench.train_throughput --algorithm "$algo" --num-envs 1024 16384 \
    --chunk 5 --repeats 2 --name "train_throughput_${algo}_gpu"
done
ls -la "$OUT"
