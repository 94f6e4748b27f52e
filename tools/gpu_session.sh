#!/usr/bin/env bash
# One GPU-machine session: benchmarks (physics, full env step on plane/terrain, terrain contact options) and a
# short teacher training run. Results land in $OUT (the device tool returns at most 8 files, 2 folders deep).
# usage (on the GPU machine, after the devpack setup): bash tools/gpu_session.sh [TRAIN_SECONDS] [BENCH=1]
set -u
train_s=${1:-200}
bench=${2:-1}
out=${OUT:-/tmp/out}; mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
if [ "$bench" = 1 ]; then
  timeout 420 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 16384 --bench sim env_step \
    --seconds 2 --repeat 2 --out "$out/bench_gpu.json" 2>&1 | grep -v "^Module" | tee "$out/bench.log"
  timeout 150 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 --bench terrain_options \
    --seconds 2 --repeat 2 --out "$out/bench_terrain_gpu.json" 2>&1 | grep -v "^Module" | tee -a "$out/bench.log"
fi
if [ "$train_s" -gt 0 ]; then
  extra=""
  [ -f ckpt/teacher_gpu.pt ] && extra="--resume --checkpoint ckpt/teacher_gpu.pt"
  timeout "$train_s" python3 -m warp_biped.train --device cuda --terrain flat --num_envs 4096 --max_iterations 3000 \
    --save_interval 10 --log_root /tmp/gpu_logs $extra 2>&1 \
    | grep -E "Learning iteration|Steps per second|Mean reward|Mean episode length|style_reward|amp_acc|tracking_lin|error|Error|Traceback|File " \
    > "$out/train.log"
  tail -n 30 "$out/train.log"
  run=$(ls -d /tmp/gpu_logs/a1_biped/* 2>/dev/null | tail -1)
  [ -n "$extra" ] && run=ckpt  # a resumed run writes beside the checkpoint it resumed
  if [ -n "$run" ]; then
    ck=$(ls "$run"/model_*.pt | sort -t_ -k2 -n | tail -1); cp "$ck" "$out/teacher_gpu.pt"
    tar czf "$out/train_run.tgz" -C "$run" --exclude='*.pt' .
  fi
fi
ls -la "$out"
