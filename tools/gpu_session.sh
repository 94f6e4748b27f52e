#!/usr/bin/env bash
# One GPU-machine session, in stages, each writing into $OUT as it goes (a call cut short still returns them).
# usage (on the GPU machine, after the devpack setup): bash tools/gpu_session.sh STAGE...
# A call whose machine is taken back returns nothing, not even what its stages wrote: give each measurement a
# call of its own (STAGE bundle), chained at once while the machine is warm.
#   bench          physics + full env step (plane, rough) at 4,096 and 16,384 worlds, terrain contact options
#   quick          plane env step at 4,096/16,384, rough at 4,096, a short eval + play on CUDA
#   contacts16k    env step (plane, rough) at 16,384 with the plane's Newton contacts (391 s on a fresh H100, each
#                  env ~170 s of build and compilation: give it a call of its own with BENCH_LIMIT=540, which also
#                  warms the kernel cache for training; on a warm machine BENCH_LIMIT=150 is enough);
#                  ENV_SET="njmax=128 nconmax=32" measures EnvCfg overrides, ENV_TERRAINS="plane" picks the envs
#   solver16k      the solver-iteration cap at 16,384: env step (ENV_TERRAINS, default plane rough) at each of
#                  SOLVER_CAPS (default "20 4 2": EnvCfg.solver_iterations); ~3-4 min warm for the defaults, so
#                  split it (ENV_TERRAINS=plane SOLVER_CAPS="20 4", ...) into calls of ~2 min
#   counts16k      the shipped teacher's per-substep solver counts on the plane at 16,384 (tools/solver_iterations.py,
#                  20 steps, eager: the CUDA loop runs as long as the slowest world), ~1-2 min warm
#   options16k     the plane's contacts (Newton vs MuJoCo's own), the mesh and the heightfield through Newton in
#                  terrain_options at 16,384 (TERRAIN_MODES="..." picks others)
#   profile        env step broken down into env kernels, physics kernels and launch/host overhead, and in graph
#                  mode into Simulator.step, MuJoCo's model hand-overs and the rest (PROFILE_TERRAINS="plane")
#   measure        env profile (plane, rough) at 16,384 + training env-steps/s at 4,096 and 16,384, ~5 min
#   measure2       eval/play on CUDA with the shipped student, then refgen throughput, 4-9 min
#   cudaeval       eval/play on CUDA with the shipped student only
#   measure3       eval/play on CUDA with the shipped student, then the env profile at 16,384 (~5-8 min fresh)
#   tf32           training env-steps/s at 16,384 with FP32 matmuls, then with TF32 (same call, ~3 min warm)
#   syncab         training env-steps/s at 16,384 with rsl-rl's per-step NaN check and episode logging (ten host
#                  syncs a step), then with train.sync_free_rollout (the default; same call, ~3 min warm)
#   scale32k       training env-steps/s of the flat teacher at 32,768 envs, 8 iterations
#   rollout16k     bench_kernels --bench rollout at 16,384: the rollout loop with rsl-rl's per-step syncs, without
#                  them, and BipedEnv.step alone, one env each (ROLLOUT_TERRAINS="plane rough"; ~2-4 min warm);
#                  then each part of a sync-free step alone (act, env, book-keeping) and the host syncs it makes
#   update16k      bench_kernels --bench update at 16,384: one PPO + AMP update's seconds, the GPU's busy time in it
#                  (torch profiler) and its host syncs (UPDATE_TERRAINS, default "plane"; ~1-2 min warm)
#   rough:S,N      rough teacher for S seconds with N envs: resumed from this machine's last one, else from a carried
#                  RO_INIT (a new run --init_from it, e.g. assets/a1/policies/teacher_policy.pt: actor only, fresh
#                  critic after a warm-up), else a carried RO_TEACHER (default ckpt/teacher_rough_gpu.pt, a slim resume
#                  checkpoint), else started from ckpt/teacher_rough_cpu.pt; slim resume + policy + the run folder (tensorboard events) into $OUT;
#                  TRAIN_SET="env.collide_interval=2 ..." passes --set overrides (also on resume; to finetune and
#                  student too), and names the stage's outputs (train_rough_env_collide_interval_2.log ...), so an
#                  A/B of two stages in one call keeps both logs
#   student:S,N    student distilled for S seconds with N envs from ST_TEACHER, else the newest rough teacher of this
#                  machine, else the carried ckpt/teacher_rough_gpu.pt
#   finetune:S,N   the carried student (FT_STUDENT, default ckpt/student_gpu.pt) trained further by PPO + AMP with the
#                  critic and discriminator of its teacher (FT_TEACHER, default ckpt/teacher_rough_gpu.pt); resumes
#                  this machine's finetune run when there is one
#   refgen         batched trajectory-optimisation throughput (gaits/s)
#   eval:CKPT      Table II + push test + plots, then a headless video, on CUDA
#   train:SECONDS  teacher training (resumes ckpt/teacher_gpu.pt when present), newest checkpoint copied to $OUT
#   trainbench:N   training env-steps/s (collection + learning) of a flat teacher with N envs, 12 iterations
#   chain:F,R,S[,N] start tools/gpu_train_chain.sh in the background (flat F s, rough R s, student S s, N envs);
#                  it outlives this call (setsid) and runs on while later calls wait on it
#   wait:SECONDS   wait for the chain (at most SECONDS), then copy what it has made so far into $OUT
#   commitab16k    env step at 16,384 (ENV_TERRAINS, default plane): the commit in a carried ab_base.tar against
#                  this tree, alternately (AB_RUNS, default "base this base this"; BENCH_LIMIT s each, default 80)
#   cachein        nothing more than every call does first: restore a carried .warpcache/ (see cacheout) and
#                  gather carried checkpoint parts (ckpt/parts/, see below)
#   bundle         last: every output but the checkpoint and cache parts into $OUT/bundle.tgz (at most 8 files
#                  come back from a call)
#   cacheout       this machine's Warp kernel cache (CUDA modules compiled so far) into $OUT as xz parts of 15 MB;
#                  put them in .warpcache/ here and carry that folder (beside the checkpoint, not with p1 or p2):
#                  every later call restores them first, sparing a fresh machine's minutes of compilation
#                  (tools/warp_cache_aot.py makes such parts on a CPU machine: the env's modules compiled for sm_90)
#
# Start-up with a kernel cache (tools/devpack_split.sh 3 makes three ~38 MB parts, so the cache and the checkpoint fit
# beside them): 1. carry .devpack/p1: `bash .devpack/p1/setup.sh`; 2. carry .devpack/p2 and .warpcache:
# `bash .devpack/p2/setup.sh && bash tools/gpu_session.sh cachein`; 3. carry .devpack/p3, .whl and
# ckpt/teacher_rough_gpu.pt: setup, the .whl install, then `bash tools/gpu_session.sh rough:S,16384 ...`.
set -u
out=${OUT:-/tmp/out}; mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
quiet() { grep -v "^Module .* on device\|^Warp CUDA"; }  # keeps ModuleNotFoundError
# watchdog: a run that eats the host's memory is killed before it takes the machine down with it
( while sleep 2; do a=$(awk '/MemAvailable/ {print int($2/1048576)}' /proc/meminfo)
    [ "$a" -lt 12 ] && { echo "watchdog: ${a} GB free, killing python" | tee -a "$out/watchdog.log"; pkill -9 python3; }
  done ) &
wd=$!
trap 'kill $wd 2>/dev/null' EXIT
# a carried kernel cache (stage cacheout of an earlier machine): restored once per machine, before anything compiles
cache_dir=${WARP_CACHE_PATH:-$HOME/.cache/warp}
if ls .warpcache/warpcache.part.* > /dev/null 2>&1 && [ ! -f /tmp/warpcache.restored ]; then
  mkdir -p "$cache_dir" && cat .warpcache/warpcache.part.* | xz -d | tar xf - -C "$cache_dir" \
    && touch /tmp/warpcache.restored && echo "warp cache: $(ls "$cache_dir"/*/ | wc -l) modules restored"
fi
# checkpoints too big to travel beside a devpack part: split them into ckpt/parts/NAME.part.NN (split -b 14M -d),
# carry one part with each setup call and run `bash tools/gpu_session.sh cachein` in each: the parts gather in
# /tmp/ckparts and /tmp/ckparts/NAME.pt is re-assembled from those present (e.g. RO_TEACHER=/tmp/ckparts/NAME.pt)
if ls ckpt/parts/*.part.* > /dev/null 2>&1; then
  mkdir -p /tmp/ckparts && cp ckpt/parts/*.part.* /tmp/ckparts/
  for name in $(ls /tmp/ckparts/*.part.* | sed 's/\.part\.[0-9]*$//' | sort -u); do
    cat "$name".part.* > "$name.pt" && echo "checkpoint parts: $name.pt ($(ls "$name".part.* | wc -l) parts)"
  done
fi
newest() { python3 -c 'import sys; from warp_biped.checkpoints import newest_checkpoint as n; print(n(sys.argv[1]))' "$1"; }
profile16k() {  # where the env step's time goes at 16,384 envs (kernels per group, launch/host gap)
  timeout "$1" python3 tools/bench_kernels.py --device cuda --num_worlds 16384 --bench env_profile \
    --env_terrains ${PROFILE_TERRAINS:-plane rough} --seconds 2 --out "$out/profile_gpu.json" 2>&1 | quiet \
    | tee "$out/profile.log"
}
cuda_eval_play() {  # eval limit, play limit, seconds, terrains, [eval args]: shipped student, eval then a GIF
  timeout "$1" python3 -m warp_biped.eval --checkpoint student --device cuda --seconds "$3" --terrains "$4" \
    --speeds 1.0 --parts table,push --out "$out/eval_cuda" "${@:5}" 2>&1 | quiet | tail -n 12 | tee "$out/eval.log"
  timeout "$2" python3 -m warp_biped.play --checkpoint student --device cuda --seconds "$3" \
    --out "$out/play_cuda.gif" 2>&1 | quiet | tail -n 3 | tee -a "$out/eval.log"
}
trainbench() {  # training env-steps/s (collection + learning): flat teacher, $1 envs, $2 iterations, [$4 precision],
  local prec=${4:-high} sync=${5:-true}  # [$5 train.sync_free_rollout]
  timeout "$3" python3 -m warp_biped.train --device cuda --terrain flat --num_envs "$1" --max_iterations "$2" \
    --save_interval 1000 --log_root /tmp/trainbench_logs --set "train.cuda_matmul_precision=$prec" \
    --set "train.sync_free_rollout=$sync" 2>&1 \
    | grep -E "Steps per second|Collection time|Learning time|Error|Traceback" \
    | tee "$out/trainbench_$1_${prec}_sync_free_$sync.log" | tail -n 6
}
for stage in "$@"; do
  echo "== $stage $(date +%T)"
  case "$stage" in
  quick)  # the numbers that matter most, inside ~6 minutes
    timeout 150 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 16384 --bench sim env_step \
      --env_terrains plane --seconds 2 --repeat 1 --out "$out/bench_gpu.json" 2>&1 | quiet | tee "$out/bench.log"
    timeout 120 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 --bench env_step \
      --env_terrains rough --seconds 2 --repeat 1 --out "$out/bench_gpu_rough.json" 2>&1 | quiet | tee -a "$out/bench.log"
    timeout 100 python3 -m warp_biped.eval --checkpoint teacher --device cuda --seconds 5 \
      --terrains uniform,stairs --speeds 1.0 --parts table,push --out /tmp/eval_out 2>&1 | quiet | tail -n 30 | tee "$out/eval.log"
    MUJOCO_GL=egl timeout 60 python3 -m warp_biped.play --checkpoint teacher --device cuda --seconds 3 \
      --out "$out/play_cuda.gif" 2>&1 | quiet | tail -n 5 | tee -a "$out/eval.log" ;;
  profile) profile16k 200 ;;
  contacts16k)  # ENV_SET="collide_interval=2" (space-separated KEY=VALUE) measures EnvCfg overrides
    timeout "${BENCH_LIMIT:-560}" python3 tools/bench_kernels.py --device cuda --num_worlds 16384 --bench env_step \
      --env_terrains ${ENV_TERRAINS:-plane rough} --seconds 2 --repeat 1 ${ENV_SET:+--env_set $ENV_SET} \
      --out "$out/bench_env16k${ENV_SET:+_${ENV_SET//[^a-z0-9]/_}}.json" 2>&1 | quiet | tee -a "$out/bench.log" ;;
  solver16k)  # mujoco_warp's capture_while pays the slowest world's iterations every substep: the cap's price
    for cap in ${SOLVER_CAPS:-20 4 2}; do
      timeout "${BENCH_LIMIT:-150}" python3 tools/bench_kernels.py --device cuda --num_worlds 16384 --bench env_step \
        --env_terrains ${ENV_TERRAINS:-plane rough} --seconds 2 --repeat 1 --env_set solver_iterations=$cap \
        --out "$out/bench_env16k_solver_iterations_$cap.json" 2>&1 | quiet | tee -a "$out/bench_solver.log"
    done ;;
  counts16k)
    timeout "${BENCH_LIMIT:-150}" python3 tools/solver_iterations.py --device cuda --num_envs 16384 --steps 20 \
      --terrains plane --out "$out/solver_counts_16k.json" 2>&1 | quiet | tee -a "$out/bench_solver.log" ;;
  options16k)
    timeout "${BENCH_LIMIT:-560}" python3 tools/bench_kernels.py --device cuda --num_worlds 16384 --bench terrain_options \
      --terrain_modes ${TERRAIN_MODES:-plane plane_mujoco mesh mesh_feet heightfield_newton} --collide_intervals 1 2 --seconds 2 --repeat 1 \
      --out "$out/bench_terrain16k.json" 2>&1 \
      | quiet | tee -a "$out/bench.log" ;;
  measure)  # what the open issues still lack (~4-6 min): env profile at 16,384, training env-steps/s at 4,096/16,384
    profile16k 240  # first: it pays the fresh machine's kernel compilation
    trainbench 4096 10 120
    trainbench 16384 10 90 ;;
  measure2)  # eval + play on CUDA with the shipped policies, then refgen throughput (4-9 min on a fresh machine)
    cuda_eval_play 240 120 5 uniform,stairs
    timeout 150 python3 -m warp_biped.refgen --bench --device cuda --bench-sizes 1 128 512 \
      --bench-json "$out/refgen_gpu.json" 2>&1 | quiet | tail -n 20 | tee "$out/refgen.log" ;;
  cudaeval) cuda_eval_play 420 150 3 uniform --num_envs 64 ;;  # small; a fresh H200 spent >190 s compiling
  measure3) cuda_eval_play 230 90 5 uniform,stairs; profile16k 200 ;;
  tf32) trainbench 16384 10 100 highest; trainbench 16384 10 100 high ;;
  syncab)  # rsl-rl's per-step syncs, then none (SYNCAB_ITERS, SYNCAB_LIMIT: iterations and seconds of each run)
    trainbench 16384 "${SYNCAB_ITERS:-10}" "${SYNCAB_LIMIT:-110}" high false
    trainbench 16384 "${SYNCAB_ITERS:-10}" "${SYNCAB_LIMIT:-110}" high true ;;
  scale32k) trainbench 32768 8 150 high true ;;  # does a larger batch of envs raise training env-steps/s?
  rollout16k)  # the rollout loop with and without rsl-rl's per-step syncs, and the env step alone (ROLLOUT_TERRAINS)
    timeout "${BENCH_LIMIT:-280}" python3 tools/bench_kernels.py --device cuda --num_worlds 16384 --bench rollout \
      --env_terrains ${ROLLOUT_TERRAINS:-plane} --seconds 4 --repeat 2 --out "$out/bench_rollout_16k.json" 2>&1 \
      | quiet | tee "$out/bench_rollout.log" ;;
  update16k)  # the learning phase: how much of an update is the GPU's work, how much the host's launching and waiting
    timeout "${BENCH_LIMIT:-200}" python3 tools/bench_kernels.py --device cuda --num_worlds 16384 --bench update \
      --env_terrains ${UPDATE_TERRAINS:-plane} --repeat 3 --out "$out/bench_update_16k.json" 2>&1 \
      | quiet | tee "$out/bench_update.log" ;;
  rough:*|student:*|finetune:*)  # foreground training; checkpoints stay in /tmp/fg for the next call on this machine
    IFS=, read -r secs envs <<< "${stage#*:}"
    name=${stage%%:*}; fg=/tmp/fg; mkdir -p "$fg/logs"
    prev=$(ls -d "$fg"/logs/a1_biped/*_teacher_rough 2>/dev/null | tail -1)
    if [ "$name" = rough ]; then
      if [ -n "$prev" ]; then src=(--resume --load_run "$prev")
      elif [ -n "${RO_INIT:-}" ]; then src=(--init_from "$RO_INIT")  # e.g. the shipped policy-only teacher
      elif [ -f "${RO_TEACHER:-ckpt/teacher_rough_gpu.pt}" ]; then  # new run folder
        src=(--resume --checkpoint "${RO_TEACHER:-ckpt/teacher_rough_gpu.pt}")
      else src=(--init_from ckpt/teacher_rough_cpu.pt); fi
      args=(--terrain rough --run_name teacher_rough "${src[@]}")
    elif [ "$name" = finetune ]; then  # the carried pair (FT_TEACHER, FT_STUDENT), or this machine's finetune run
      ftprev=$(ls -d "$fg"/logs/a1_biped/*_finetune 2>/dev/null | tail -1)
      if [ -n "$ftprev" ]; then args=(--stage finetune --resume --load_run "$ftprev")
      else args=(--stage finetune --run_name finetune --teacher "${FT_TEACHER:-ckpt/teacher_rough_gpu.pt}"
                 --student "${FT_STUDENT:-ckpt/student_gpu.pt}"); fi
    else
      # the teacher: ST_TEACHER if set, else this machine's newest rough teacher, else the carried one
      if [ -n "${ST_TEACHER:-}" ]; then t=$ST_TEACHER; elif [ -n "$prev" ]; then t=$(newest "$prev")
      else t=ckpt/teacher_rough_gpu.pt; fi
      args=(--terrain rough --stage student --run_name student --teacher "$t")
    fi
    for kv in ${TRAIN_SET:-}; do args+=(--set "$kv"); done  # e.g. TRAIN_SET="env.collide_interval=2"
    tag=$name${TRAIN_SET:+_${TRAIN_SET//[^a-z0-9]/_}}  # outputs named by stage and overrides: A/B runs in one call
    # a long TRAIN_SET would make file names over the 255-byte limit: then the stage + a hash, the overrides in a file
    [ ${#tag} -gt 80 ] && tag="${name}_set$(printf %s "$TRAIN_SET" | md5sum | cut -c1-8)"
    [ -n "${TRAIN_SET:-}" ] && printf '%s\n' "$TRAIN_SET" > "$out/${tag}_train_set.txt"
    echo "train ${args[*]}"
    timeout -s INT "$secs" python3 -m warp_biped.train --device cuda --num_envs "$envs" --max_iterations 100000 \
      --save_interval 20 --log_root "$fg/logs" "${args[@]}" 2>&1 \
      | grep -E "Learning iteration|Steps per second|Collection time|Learning time|Mean reward|Mean episode length|style_reward|amp_acc|tracking_lin|feet_clearance|terrain_level|roa_|latent-adaptation|imitation|reconstruction|value_function|interrupted|Error|Traceback|File " \
      > "$out/train_$tag.log"
    tail -n 24 "$out/train_$tag.log"
    run=$(ls -d "$fg"/logs/a1_biped/*_teacher_rough | tail -1)
    [ "$name" = student ] && run=$(ls -d "$fg"/logs/a1_biped/*_student | tail -1)
    [ "$name" = finetune ] && run=$(ls -d "$fg"/logs/a1_biped/*_finetune | tail -1)
    ck=$(newest "$run"); echo "newest: $ck"
    python3 tools/slim_checkpoint.py --policy "$ck" "$out/${tag}_policy.pt"
    # every network but no optimizer state (a few MB, into the bundle): a later checkout can --init_from it
    [ "$name" = student ] || python3 tools/slim_checkpoint.py --weights "$ck" "$out/${tag}_weights.pt"
    if [ "$name" = rough ]; then  # ~28 MB: parts of 12 MB come back (one file over ~16 MB would be left out)
      python3 tools/slim_checkpoint.py "$ck" /tmp/teacher_rough_resume.pt
      rm -f "$out"/teacher_rough_resume.pt.part.*
      split -b 12M -d /tmp/teacher_rough_resume.pt "$out/teacher_rough_resume.pt.part."
    fi
    tar czf "$out/${tag}_run.tgz" -C "$run" --exclude='*.pt' . ;;
  bench)
    timeout 200 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 16384 --bench sim env_step \
      --env_terrains plane --seconds 2 --repeat 2 --out "$out/bench_gpu.json" 2>&1 | quiet | tee "$out/bench.log"
    timeout 200 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 --bench env_step \
      --env_terrains rough --seconds 2 --repeat 2 --out "$out/bench_gpu_rough.json" 2>&1 | quiet | tee -a "$out/bench.log"
    timeout 150 python3 tools/bench_kernels.py --device cuda --num_worlds 4096 --bench terrain_options \
      --seconds 2 --repeat 2 --out "$out/bench_terrain_gpu.json" 2>&1 | quiet | tee -a "$out/bench.log" ;;
  refgen)
    timeout 200 python3 -m warp_biped.refgen --bench --device cuda --bench-sizes 1 128 1024 \
      --bench-json "$out/refgen_gpu.json" 2>&1 | quiet | tail -n 20 | tee "$out/refgen.log" ;;
  eval:*)
    ck=${stage#eval:}
    timeout 240 python3 -m warp_biped.eval --checkpoint "$ck" --device cuda --seconds 10 --out /tmp/eval_out \
      2>&1 | quiet | tail -n 40 | tee "$out/eval.log"
    MUJOCO_GL=egl timeout 90 python3 -m warp_biped.play --checkpoint "$ck" --device cuda --terrain stairs --out /tmp/eval_out/play.gif \
      2>&1 | quiet | tail -n 5 | tee -a "$out/eval.log"
    tar czf "$out/eval_out.tgz" -C /tmp/eval_out . ;;
  train:*)
    train_s=${stage#train:}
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
      ck=$(newest "$run"); python3 tools/slim_checkpoint.py "$ck" "$out/teacher_gpu.pt"
      tar czf "$out/train_run.tgz" -C "$run" --exclude='*.pt' .
    fi ;;
  trainbench:*) trainbench "${stage#trainbench:}" 12 240 ;;
  chain:*)
    IFS=, read -r f r s n <<< "${stage#chain:}"
    setsid nohup bash tools/gpu_train_chain.sh "$f" "$r" "$s" "${n:-4096}" > /dev/null 2>&1 < /dev/null &
    sleep 20; tail -n 5 /tmp/chain/chain.log ;;
  wait:*)
    end=$(( $(date +%s) + ${stage#wait:} ))
    while [ ! -f /tmp/chain/done ] && [ "$(date +%s)" -lt "$end" ]; do sleep 10; done
    kill $wd 2>/dev/null  # training uses the memory it needs; the chain has its own time limits
    tail -n 40 /tmp/chain/chain.log
    cp /tmp/chain/out/* "$out/" 2>/dev/null  # at the end: 3 policies, logs, 2 evals, teacher_resume.pt (+ device.txt)
    if [ ! -f /tmp/chain/done ]; then  # not finished: the log and the newest teacher to resume from
      cp /tmp/chain/chain.log "$out/"
      latest=$(ls -t /tmp/chain/teacher_*_resume.pt 2>/dev/null | head -1)
      [ -n "$latest" ] && cp "$latest" "$out/"
    fi ;;
  commitab16k)  # BipedEnv.step at 16,384 (ENV_TERRAINS, default plane), the commit packed in ab_base.tar (made with
    # `git archive -o ab_base.tar REV pyproject.toml warp_biped kernels terrains refgen tools assets/__init__.py assets/a1/*.xml
    # assets/a1/motions` and carried) against this tree, alternately, each with its own bench_kernels.py
    if [ ! -d /tmp/ab_base/proj ]; then
      rm -rf /tmp/ab_base && mkdir -p /tmp/ab_base/src && tar xf ab_base.tar -C /tmp/ab_base/src \
        && (cd /tmp/ab_base/src && PYTHONPATH=/tmp/devpack/site python3 -m pip install -q --no-deps \
            --no-build-isolation --no-index --target /tmp/ab_base/proj . > /tmp/ab_base/install.log 2>&1) \
        || { tail -n 5 /tmp/ab_base/install.log; echo "commitab16k: no base tree"; continue; }
    fi
    for run in ${AB_RUNS:-base this base this}; do
      src=.; pp=${PYTHONPATH:-}
      [ "$run" = base ] && { src=/tmp/ab_base/src; pp=/tmp/ab_base/proj${PYTHONPATH:+:$PYTHONPATH}; }
      PYTHONPATH=$pp timeout "${BENCH_LIMIT:-80}" python3 "$src/tools/bench_kernels.py" --device "${AB_DEVICE:-cuda}" \
        --num_worlds "${AB_WORLDS:-16384}" --bench env_step --env_terrains ${ENV_TERRAINS:-plane} --seconds 2 --repeat 1 \
        --out "$out/bench_ab_${run}_$(date +%H%M%S).json" 2>&1 | quiet | sed "s/^/[$run] /" | tee -a "$out/bench_ab.log"
    done ;;
  cachein) ;;  # the restore above is all
  bundle)  # at most 8 files come back: everything but the 12-15 MB parts into one bundle.tgz (policies, logs, runs)
    (cd "$out" && ls | grep -v -E '\.part\.[0-9]+$|^bundle\.tgz$' | tar czf bundle.tgz --remove-files -T -)
    # a file over 16 MB would not come back: split a large bundle (cat bundle.tgz.part.* | tar xz)
    if [ "$(stat -c %s "$out/bundle.tgz")" -gt 15000000 ]; then
      split -b 14M -d "$out/bundle.tgz" "$out/bundle.tgz.part." && rm "$out/bundle.tgz"
    fi
    ls -la "$out" ;;
  cacheout)
    tar cf - -C "$cache_dir" . | xz -T0 -3 | split -b 15M -d - "$out/warpcache.part."
    ls -la "$out"/warpcache.part.* ;;
  *) echo "unknown stage $stage" ;;
  esac
done
ls -la "$out"
