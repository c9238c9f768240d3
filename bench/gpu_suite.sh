#!/usr/bin/env bash
# The GPU benchmark suite in one device command (issues 2, 3, 4): environment step rate
# against bare MJX, training throughput of TASRP and MAPPO at 1,024 / 4,096 / 16,384 envs,
# the other three algorithms at the paper's 1,024 envs (Table 8), and three vmapped TASRP
# seeds. Each piece has its own time limit so one slow compile cannot eat the whole
# 10-minute command; every piece writes its JSON after each size.
#   TASRP_COMMIT=<sha> bash scripts/gpu.sh bash bench/gpu_suite.sh
set -uo pipefail
cd "$(dirname "$0")/.."
timeout 100 python3 -m bench.env_throughput --envs 1024 4096 16384 65536 --repeats 3 \
  --name env_throughput_gpu
for algo in tasrp mappo; do
  timeout 110 python3 -m bench.train_throughput --algorithm "$algo" --num-envs 1024 4096 16384 \
    --chunk 5 --repeats 2 --name "train_throughput_${algo}_gpu"
done
for algo in happo hatrpo macpo; do
  timeout 60 python3 -m bench.train_throughput --algorithm "$algo" --num-envs 1024 \
    --chunk 5 --repeats 2 --name "train_throughput_${algo}_gpu"
done
timeout 60 python3 -m bench.train_throughput --algorithm tasrp --num-envs 1024 --seeds 3 \
  --chunk 5 --repeats 2 --name train_throughput_tasrp_3seeds_gpu
ls -la "$OUT"
