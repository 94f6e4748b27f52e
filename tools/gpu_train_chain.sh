#!/usr/bin/env bash
# The paper's training order on one GPU, as one background job that outlives the device call that starts it:
# flat-ground teacher (AMP) -> the same teacher on the terrain curriculum (--init_from) -> student distillation
# -> Table II / push test / plots of both, and a GIF of the student. Each stage runs for a wall-clock budget
# (timeout, then the newest periodic checkpoint is used). Results collect in $CHAIN/out, progress in $CHAIN/chain.log.
#
# usage (GPU machine, devpack env loaded): setsid bash tools/gpu_train_chain.sh FLAT_S ROUGH_S STUDENT_S [ENVS] &
# `bash tools/gpu_session.sh chain:FLAT_S,ROUGH_S,STUDENT_S` starts it; `wait:SECONDS` collects what it has so far.
set -u
flat_s=$1 rough_s=$2 student_s=$3 envs=${4:-4096}
chain=${CHAIN:-/tmp/chain}
dev=${DEVICE:-cuda}  # DEVICE=cpu and EVAL_ARGS="--seconds 2 --terrains uniform --speeds 1.0" for a smoke run here
mkdir -p "$chain/out" "$chain/logs"
log="$chain/chain.log"
exec >>"$log" 2>&1
export PYTHONUNBUFFERED=1
say() { echo "[chain $(date +%T)] $*"; }
keep='Learning iteration|Steps per second|Collection time|Learning time|Mean reward|Mean episode length|style_reward|amp_acc|tracking_lin|terrain_level|imitation|reconstruction|error|Error|Traceback|File '
newest() { python3 -c 'import sys; from warp_biped.checkpoints import newest_checkpoint as n; print(n(sys.argv[1]))' "$1" 2>/dev/null; }
run_stage() {  # name seconds args...: one training run under its budget; prints the newest checkpoint
  local name=$1 secs=$2; shift 2
  say "$name: ${secs}s budget: train $*"
  timeout -s INT "$secs" python3 -m warp_biped.train --device "$dev" --num_envs "$envs" --max_iterations 100000 \
    --save_interval "${SAVE_INTERVAL:-20}" --log_root "$chain/logs" --run_name "$name" "$@" 2>&1 | grep -E "$keep" > "$chain/$name.log"
  local run; run=$(ls -d "$chain"/logs/a1_biped/*_"$name" 2>/dev/null | tail -1)
  local ck; ck=$(newest "$run")
  say "$name: ended, newest checkpoint ${ck:-none}; last lines:"; tail -n 14 "$chain/$name.log"
  [ -n "$ck" ] || { say "$name: no checkpoint, chain stops"; return 1; }
  python3 tools/slim_checkpoint.py --policy "$ck" "$chain/out/${name}_policy.pt"
  python3 tools/slim_checkpoint.py "$ck" "$chain/${name}_resume.pt"
  echo "$ck" > "$chain/$name.ckpt"
}
evaluate() {  # name: Table II, push, plots on CUDA
  local name=$1
  say "eval $name"
  timeout 300 python3 -m warp_biped.eval --checkpoint "$chain/out/${name}_policy.pt" --device "$dev" \
    --out "$chain/eval_$name" ${EVAL_ARGS:-} 2>&1 | grep -v "^Module\|^Warp CUDA" | tail -n 40
}

say "start: flat ${flat_s}s, rough ${rough_s}s, student ${student_s}s, ${envs} envs"
run_stage teacher_flat "$flat_s" --terrain flat || exit 1
teacher=$(cat "$chain/teacher_flat.ckpt")
if [ "$rough_s" -gt 0 ] && run_stage teacher_rough "$rough_s" --terrain rough --init_from "$teacher"; then
  teacher=$(cat "$chain/teacher_rough.ckpt")
fi
tname=$(basename "$(dirname "$teacher")" | sed 's/.*_teacher_/teacher_/')
if [ "$student_s" -gt 0 ] && run_stage student "$student_s" --stage student --teacher "$teacher"; then
  evaluate student
  MUJOCO_GL=egl timeout 120 python3 -m warp_biped.play --checkpoint "$chain/out/student_policy.pt" --device "$dev" \
    --seconds "${PLAY_SECONDS:-6}" --terrain plane --speed 1.0 --out "$chain/eval_student/play_student.gif" 2>&1 | tail -n 3
fi
evaluate "$tname"
tar czf "$chain/out/logs.tgz" -C "$chain" --exclude='*.pt' logs $(cd "$chain" && ls *.log)
cp "$(ls -t "$chain"/teacher_*_resume.pt | head -1)" "$chain/out/teacher_resume.pt"  # to continue next session
for d in "$chain"/eval_*; do [ -d "$d" ] && tar czf "$chain/out/$(basename "$d").tgz" -C "$d" .; done
say "done"
touch "$chain/done"
