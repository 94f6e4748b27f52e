#!/usr/bin/env bash
# One GPU-machine session in one command: benchmarks, batched refgen, a short teacher training run.
# Results land in $OUT (top level: the device tool returns at most 8 files, 2 folders deep).
# usage (on the GPU machine, after the devpack setup): bash tools/gpu_session.sh [TRAIN_SECONDS]
set -u
train_s=${1:-240}
out=${OUT:-/tmp/out}; mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
python3 tools/bench_kernels.py --device cuda --num_worlds 4096 16384 --bench sim --seconds 2 --repeat 2 \
  --out "$out/bench_sim_gpu.json" 2>&1 | grep -v "^Module" | tee "$out/bench.log"
if python3 tools/bench_kernels.py --help | grep -q env_step; then
  python3 tools/bench_kernels.py --device cuda --num_worlds 4096 16384 --bench env_step --seconds 2 --repeat 2 \
    --out "$out/bench_env_gpu.json" 2>&1 | grep -v "^Module" | tee -a "$out/bench.log"
fi
timeout 120 python3 -m warp_biped.refgen --bench --device cuda 2>&1 | grep -v "^Module" | tee -a "$out/bench.log"
timeout "$train_s" python3 -m warp_biped.train --device cuda --terrain flat --num_envs 4096 --max_iterations 1000 \
  --save_interval 25 --log_root /tmp/gpu_logs 2>&1 | grep -E "Learning iteration|Steps per second|Mean reward|Mean episode length|style_reward|amp_acc|tracking_lin|error|Error|Traceback|File " \
  > "$out/train.log"
tail -n 40 "$out/train.log"
run=$(ls -d /tmp/gpu_logs/a1_biped/* 2>/dev/null | tail -1)
if [ -n "$run" ]; then
  ck=$(ls "$run"/model_*.pt | sort -t_ -k2 -n | tail -1); cp "$ck" "$out/teacher_gpu.pt"
  tar czf "$out/train_run.tgz" -C "$run" --exclude='*.pt' .
fi
ls -la "$out"
