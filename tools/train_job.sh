#!/usr/bin/env bash
# One training stage for a fixed wall time, leaving in one folder everything a later machine needs to go on.
#
# usage: bash tools/train_job.sh STAGE SECONDS NUM_ENVS OUT_DIR [train flags, e.g. --set env.rewards.alive=-1 ...]
#   STAGE     teacher (rough terrain, PPO + AMP) or student (distilled from the teacher)
#   SECONDS   wall time of the training process; it is interrupted with SIGINT then (it saves and exits)
#   OUT_DIR   receives STAGE.pt (the slim resumable state), STAGE_policy.pt (what eval/play/export read),
#             STAGE_train.log and STAGE_run.tgz (the run folder without checkpoints: configs, tensorboard events)
#
# Where it starts from: this machine's own earlier run of the stage (under $JOB_LOG_ROOT) with its full state; else
# the campaign state $CAMPAIGN_DIR/STAGE.pt (default assets/a1/campaign) when it exists (--resume: iteration count,
# optimizers and normalizers go on, with fresh episodes; NUM_ENVS is the state's own). Otherwise a teacher starts --init_from $INIT
# (default the shipped assets/a1/policies/teacher_policy.pt) and a student distils $TEACHER (default the teacher's
# campaign state). A kernel cache made by tools/warp_cache_aot.py in .warpcache/ is restored first, once per machine.
set -uo pipefail
[ $# -ge 4 ] || { sed -n 2,15p "$0"; exit 2; }
stage=$1 secs=$2 envs=$3 out=$4; shift 4
case "$stage" in teacher|student) ;; *) echo "train_job.sh: STAGE must be teacher or student, got '$stage'" >&2; exit 2;; esac
[[ "$secs" =~ ^[0-9]+$ && "$envs" =~ ^[0-9]+$ ]] || { echo "train_job.sh: SECONDS and NUM_ENVS must be integers, got '$secs' '$envs'" >&2; exit 2; }
cd "$(dirname "$0")/.."
mkdir -p "$out"
export PYTHONUNBUFFERED=1
export PYTHONSAFEPATH=1  # python -P: the installed package, not this checkout's folder (which only an editable install maps)
device=${DEVICE:-cuda}
campaign=${CAMPAIGN_DIR:-assets/a1/campaign}

cache_dir=${WARP_CACHE_PATH:-$HOME/.cache/warp}
if ls .warpcache/warpcache.part.* > /dev/null 2>&1 && [ ! -f "$cache_dir/.aot_restored" ]; then
  mkdir -p "$cache_dir" && cat .warpcache/warpcache.part.* | xz -d | tar xf - -C "$cache_dir" \
    && touch "$cache_dir/.aot_restored" && echo "kernel cache restored into $cache_dir"
fi

logs=${JOB_LOG_ROOT:-/tmp/train_job_logs}
prev=$(ls -dt "$logs"/a1_biped/*_campaign_"$stage" 2>/dev/null | head -1)
shape=(--task rough --num_envs "$envs")  # a resumed run keeps its own
if [ -n "$prev" ]; then  # this machine ran the stage before: its full state (episodes, curriculum levels) goes on
  src=(--resume --load_run "$(basename "$prev")"); shape=()
elif [ -f "$campaign/$stage.pt" ]; then
  src=(--resume --checkpoint "$campaign/$stage.pt"); shape=()
elif [ "$stage" = teacher ]; then
  src=(--init_from "${INIT:-assets/a1/policies/teacher_policy.pt}")
else
  src=(--teacher "${TEACHER:-$campaign/teacher.pt}")
fi
echo "train_job: $stage ${src[*]} for $secs s, $envs envs on $device"
t0=$(date +%s)
run_train() {  # seconds, extra flags...: train saves and stops 45 s before the deadline (--time_limit); SIGINT at it,
  # SIGKILL 60 s later, should an iteration or a save take longer
  local t=$1; shift
  timeout -s INT -k 60 "$t" python3 -m warp_biped.train --device "$device" --stage "$stage" "${shape[@]}" \
    --max_iterations 1000000 --save_interval "${SAVE_INTERVAL:-25}" --run_name "campaign_$stage" --log_root "$logs" \
    --time_limit $(( t > 90 ? t - 45 : t / 2 )) \
    "${src[@]}" "$@" >> "$out/${stage}_train.log" 2>&1
}
: > "$out/${stage}_train.log"
run_train "$secs" "$@"
rc=$?
left=$(( secs - ($(date +%s) - t0) ))
if [ "$rc" -ne 0 ] && [ "$rc" -ne 124 ] && ! grep -q "Learning iteration" "$out/${stage}_train.log" && [ "$left" -gt 120 ]; then
  # a failure before the first iteration: once more with rsl-rl's own update, which the fused one must equal
  echo "train_job: failed before its first iteration (exit $rc); again with train.fused_update=false for $left s"
  tail -n 5 "$out/${stage}_train.log"
  run_train "$left" "$@" --set train.fused_update=false
  rc=$?
fi
echo "train_job: training ended after $(( $(date +%s) - t0 )) s (exit $rc)"
grep -E "Learning iteration|Error|Traceback" "$out/${stage}_train.log" | tail -n 3
run=$(ls -dt "$logs"/a1_biped/*_campaign_"$stage" 2>/dev/null | head -1)
[ -n "$run" ] || { echo "train_job: no run folder under $logs" >&2; tail -n 30 "$out/${stage}_train.log"; exit 1; }
ck=$(python3 -c 'import sys; from warp_biped.checkpoints import newest_checkpoint as n; print(n(sys.argv[1]))' "$run") \
  || { echo "train_job: no checkpoint in $run" >&2; exit 1; }
echo "train_job: newest checkpoint $ck"
python3 tools/slim_checkpoint.py "$ck" "$out/$stage.pt" && python3 tools/slim_checkpoint.py --policy "$ck" "$out/${stage}_policy.pt"
tar czf "$out/${stage}_run.tgz" -C "$run" --exclude='*.pt' .
if [ -f "$cache_dir/.aot_restored" ]; then  # modules this machine compiled (the AOT cache lacked them): for the next
  mods=$(cd "$cache_dir" && find . -mindepth 2 -maxdepth 2 -type d -newer .aot_restored)  # tools/warp_cache_aot.py --gpu_modules
  [ -n "$mods" ] && tar czf "$out/warpcache_gpu.tgz" -C "$cache_dir" $mods && echo "train_job: $(echo "$mods" | wc -l) modules compiled here, in $out/warpcache_gpu.tgz"
fi
ls -la "$out"
