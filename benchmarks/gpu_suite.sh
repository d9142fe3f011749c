#!/usr/bin/env bash
# The GPU figures of benchmarks/RESULTS.md, in groups that each fit a 10-minute slot on one GPU.
#
#   bash benchmarks/gpu_suite.sh goals  LOGDIR   # the issues' throughput goals
#   bash benchmarks/gpu_suite.sh peer   LOGDIR   # ours and Brax's SAC, side by side
#   bash benchmarks/gpu_suite.sh agents LOGDIR   # the baselines' training, the chain's against num_envs
#   bash benchmarks/gpu_suite.sh scale  LOGDIR   # the env goals at larger batches, and fidelity's
#   bash benchmarks/gpu_suite.sh probes LOGDIR   # where the time goes, and the opt-in speedups
#   bash benchmarks/gpu_suite.sh fidelity LOGDIR  # bring_ball's `fidelity` against its goal: solver knobs, loops on the GPU
#   bash benchmarks/gpu_suite.sh linesearch LOGDIR  # MJX's line search: early-exit loop vs scan
#   bash benchmarks/gpu_suite.sh timestep LOGDIR  # bring_ball `fast` with a 2 ms timestep: its cost
#   bash benchmarks/gpu_suite.sh xla    LOGDIR   # XLA's Triton GEMM emitter for every matmul
#   bash benchmarks/gpu_suite.sh graphs LOGDIR   # XLA's command buffers for whole loops (CUDA graphs)
#   bash benchmarks/gpu_suite.sh triage LOGDIR   # the env goals at larger batches, the door's cap and stages
#   bash benchmarks/gpu_suite.sh profile LOGDIR  # the learner's kernels by scope; the door's goal sizes
#   bash benchmarks/gpu_suite.sh precision LOGDIR  # the physics' products in TF32 or float32; bring_ball's cap
#   bash benchmarks/gpu_suite.sh reproduce LOGDIR [ENV]  # the Chapter 4 comparison, one slot's worth
#   LONG_CALL=2 bash benchmarks/gpu_suite.sh long LOGDIR  # one run over several invocations on one host
#   ONLY="train door" bash benchmarks/gpu_suite.sh goals LOGDIR  # some commands of a group
#
# Needs the exported models in exported_models/ (python -m envs.bring_ball.model --export
# exported_models/bring_ball; the same for envs.door.model), and every package of pyproject.toml
# but dm-control and robosuite: the experiment commands (`reproduce`, `long`) import tyro and
# mediapy as well as mujoco, mujoco-mjx and brax. Each command has its own time
# limit, so one that runs long costs only its own figures; every figure is appended to
# $SEQSOAC_RESULTS (default benchmarks/results.jsonl) as it is measured, and each command's
# output goes to LOGDIR/<name>.log.
set -u
group=${1:?goals, peer, agents, scale, probes, fidelity, timestep, linesearch, xla, graphs, triage, profile, precision, reproduce or long}
logs=${2:?log folder}
mkdir -p "$logs"
export PYTHONUNBUFFERED=1 SEQSOAC_MODELS=${SEQSOAC_MODELS:-exported_models}
M=$SEQSOAC_MODELS
# Each agent's run of the Chapter 4 comparison (`reproduce`, `long`): 3 seeds of 1024 envs,
# under `fast` physics (bring_ball trains under `fidelity` by default, 8.3x slower to train on one H200;
# each run's networks are checked under it instead: `fidelity`, the door's `thesis`). 16 evaluation
# episodes per seed (4 until 2026-12-24, which gave one set of SAC networks 82.9 and 58.0).
CHAPTER4_RUN="--seeds 3 --num-envs 1024 --chunk-steps 100 --eval-episodes 16 --override buffer_size=300000 --physics fast"

run() {  # run NAME SECONDS COMMAND...  (skipped where $ONLY is set and does not name it)
  # With STOP_SIGNAL (e.g. INT: a training command's Ctrl-C, which checkpoints and stops) the
  # time limit sends that signal first and kills 60 s later, and the status is the command's
  # (130 after a Ctrl-C, 137 if killed); without it, a command stopped by its limit gives 124.
  local name=$1 limit=$2
  shift 2
  if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then return; fi
  echo "== $name: $*"
  timeout ${STOP_SIGNAL:+--preserve-status -s "$STOP_SIGNAL" -k 60} "$limit" "$@" 2>&1 \
    | grep -v "import warp\|import mujoco_warp" | tee "$logs/$name.log"
  return "${PIPESTATUS[0]}"
}

pack_networks() {  # pack_networks ROOT SUB PREFIX: ROOT/SUB/RUN/networks to PREFIX_RUN.tgz
  # A run's networks alone (RUN/networks, MBs; its checkpoints, GBs, stay on the host) come
  # back in an archive per run, so that each stays under the host's limit on one file (the
  # run record's archive leaves them out); the paths in it are relative to ROOT, as in the
  # record's archive, so both unpack into the same run folder.
  local path run
  for path in "$1/$2"/*/networks; do
    [ -d "$path" ] || continue
    run=$(basename "$(dirname "$path")")
    tar czf "${3}_$run.tgz" -C "$1" "$2/$run/networks"
  done
}

case $group in
goals)
  # Each goal's figure once: bring_ball's `fast` and `fidelity` env steps (the issue asks for
  # >= 16384 envs for `fast`), the door's at 8192 envs and at 16384 (its goal is for >= 8192,
  # and on one H200 8192 passed it by only 6 %), and training at 4096 envs. `fidelity` runs with
  # its loops kept on the GPU (`--device-loops`, a process of its own), as its goal was met.
  run sweep 110 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast
  run door 150 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 8192 16384 --steps 20 --variants fast
  run fidelity 130 python -m benchmarks.env_throughput --model-dir "$M/bring_ball" \
    --configs fidelity --num-envs 16384 --steps 50 --dm-control-steps 0 --device-loops
  run train 170 python -m benchmarks.train_throughput --env bring_ball --physics fast \
    --models "$M" --num-envs 4096 --batch-size 4096 --chunk-steps 50 --chunks 4 \
    --agents options-chain
  ;;
peer)
  # Ours (the options chain) and Brax's SAC on the same env and settings, in one process: Brax's
  # compiles three programs (prefill, training epoch, evaluation) and did not finish 819,200 env
  # steps with its three evaluations within 215 s on one H100, so this group has a slot of its own
  # (our SAC agent is left out to fit it: AGENTS="options-chain sac brax-sac" adds it).
  run peer 560 python -m benchmarks.train_throughput --env bring_ball --physics fast \
    --models "$M" --num-envs 4096 --batch-size 4096 --chunk-steps 50 --chunks 2 \
    --agents ${AGENTS:-options-chain brax-sac}
  ;;
agents)
  # Training throughput of the two baselines at the goal's setting (measured on one H200 only,
  # 2026-12-14), and the options chain's against num_envs around it.
  run agents 300 python -m benchmarks.train_throughput --env bring_ball --physics fast \
    --models "$M" --num-envs 4096 --batch-size 4096 --chunk-steps 50 --chunks 4 \
    --agents option-critic sac
  run chain_envs 260 python -m benchmarks.train_throughput --env bring_ball --physics fast \
    --models "$M" --num-envs 1024 16384 --batch-size 4096 --chunk-steps 50 --chunks 4 \
    --agents options-chain
  ;;
scale)
  # The goals' env figures at larger batches (the issues ask for >= 16384 and >= 8192 envs), and
  # bring_ball's `fidelity` goal.
  run bring_ball_scale 210 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 32768 65536 --steps 50 --variants fast
  run door_scale 150 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 16384 --steps 20 --variants fast
  run fidelity 170 python -m benchmarks.env_throughput --model-dir "$M/bring_ball" \
    --configs fidelity --num-envs 4096 16384 --steps 20 --dm-control-steps 0
  ;;
probes)
  SEQSOAC_MJX_SMALL_CHOLESKY=1 run sweep_chol 110 python -m benchmarks.physics_sweep \
    --model-dir "$M/bring_ball" --num-envs 16384 --steps 50 --variants fast
  SEQSOAC_MJX_SMALL_CHOLESKY=1 run door_chol 100 python -m benchmarks.physics_sweep --env door \
    --model-dir "$M/door" --num-envs 8192 --steps 20 --variants fast
  run bring_ball_breakdown 110 python -m benchmarks.step_breakdown --env bring_ball \
    --physics fast --models "$M" --num-envs 16384
  # The learner breakdown compiles four programs, three with the env: 150 s did not do on an H200.
  # (`fidelity` at 4096 envs, once here too, is `scale`'s: the group must fit its 10 minutes.)
  run learner 270 python -m benchmarks.learner_breakdown --env bring_ball --physics fast \
    --models "$M" --num-envs 4096 --batch-size 4096 --agents options-chain
  ;;
fidelity)
  # What bring_ball's `fidelity` (dm_control's solver options; envs/bring_ball/model.py says which
  # differ) costs and what it gains by each knob, side by side in one process: `fidelity` (10
  # contacts to the solver since 2026-12-24, 12 before; the line search stopping at a slope float32
  # resolves) against dm_control's line-search tolerance (`+dm-lstol`) and `fast`'s 8 contacts
  # (exact while no more than 8 touch, which scripted grasps reach). On one H200 (2026-12-21,
  # `fidelity` with 12): 84,781, 76,712 and 129,650 env steps/s at 16384 envs. Then `fidelity` with
  # its loops kept on the GPU (seqsoac_jax.device_loops, a process of its own: XLA reads the flag at
  # start): 103,184. On one H100 80GB (2026-12-24), with the loops: 88,547 with those 12 contacts
  # and 120,385 with 10 (`fidelity` since; two above what scripted grasps reach).
  run fidelity_knobs 330 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 20 --variants fidelity fidelity+dm-lstol fidelity+cap8
  run fidelity_loops 240 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 20 --variants fidelity+cap12 fidelity --device-loops
  ;;
timestep)
  # bring_ball's `fast` with 5 substeps of 2 ms against its 4 of 2.5 ms, side by side in one
  # process: SAC's policy trained under `fast` needs the 2.5 ms under `fidelity` physics (93.2
  # with it, 79.0 with 2 ms, 46.4 with dm_control's 1 ms; docs/bring_ball.md), so a `fast` with a
  # shorter step was a candidate training default. SAC trained under 2 ms did not hold either
  # (2026-12-24), and this measured 0.81x on one H200: bring_ball trains under `fidelity`. Its cost:
  run timestep 200 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast fast+dt2
  ;;
linesearch)
  # MJX's line search as a loop that stops when the batch has converged against MJX's scan
  # (envs/mjx_linesearch.py): `fidelity` and the door's `thesis` loop, the `fast` configs scan.
  run ls_bring_ball 250 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 4096 --steps 20 --variants fidelity fidelity+scan-ls
  run ls_fast 150 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast fast+while-ls
  run ls_door 150 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 8192 --steps 20 --variants fast fast+while-ls
  ;;
xla)
  # XLA's Triton GEMM emitter for every matmul, which MJX's users set for speed; MJX's matmuls
  # are many small batched ones. Each env's `fast` step without it, then with it (the flag is
  # read when the process starts, so each figure is a process of its own).
  run triton_off 100 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast
  XLA_FLAGS=--xla_gpu_triton_gemm_any=true run triton_on 100 python -m benchmarks.physics_sweep \
    --model-dir "$M/bring_ball" --num-envs 16384 --steps 50 --variants fast
  run door_triton_off 110 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 8192 --steps 20 --variants fast
  XLA_FLAGS=--xla_gpu_triton_gemm_any=true run door_triton_on 110 python -m \
    benchmarks.physics_sweep --env door --model-dir "$M/door" --num-envs 8192 --steps 20 \
    --variants fast
  ;;
graphs)
  # XLA's command buffers (CUDA graphs) for whole loops: by default XLA records runs of fusions
  # and library calls as graphs but drives every while loop (each scan: the chunk, MJX's
  # substeps and solver iterations) from the host, reading the predicate back and launching the
  # body once per iteration. WHILE and CONDITIONAL put the loops into the graphs too.
  # bring_ball's env step and the options chain's training step, each without the flag, then
  # with it (read when the process starts: a process each).
  G=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL
  run graphs_env_off 100 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast
  XLA_FLAGS=$G run graphs_env_on 100 python -m benchmarks.physics_sweep \
    --model-dir "$M/bring_ball" --num-envs 16384 --steps 50 --variants fast
  run graphs_train_off 150 python -m benchmarks.train_throughput --env bring_ball --physics fast \
    --models "$M" --num-envs 4096 --batch-size 4096 --chunk-steps 50 --chunks 4 \
    --agents options-chain
  XLA_FLAGS=$G run graphs_train_on 150 python -m benchmarks.train_throughput --env bring_ball \
    --physics fast --models "$M" --num-envs 4096 --batch-size 4096 --chunk-steps 50 --chunks 4 \
    --agents options-chain
  ;;
triage)
  # One slot for what decides the env goals' next step: bring_ball at twice the envs, the door
  # at twice the envs with its cap of 8 contacts (`fast`) and its former 12, and where the door's
  # step goes on the GPU.
  run bring_ball_32k 110 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 32768 --steps 50 --variants fast
  run door_16k 210 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 16384 --steps 20 --variants fast fast+cap12
  run door_breakdown 170 python -m benchmarks.step_breakdown --env door --physics fast \
    --models "$M" --num-envs 8192
  ;;
profile)
  # Where the options chain's training step spends its device time against our one-option SAC
  # (benchmarks/kernel_profile.py: per-kernel JSON and HLO text under LOGDIR/kernels), and the
  # door's goal at 8192 envs and above.
  run kernels 260 python -m benchmarks.kernel_profile --env bring_ball --physics fast \
    --models "$M" --num-envs 4096 --batch-size 4096 --agents options-chain sac \
    --out "$logs/kernels"
  run door_sizes 300 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 8192 16384 32768 --steps 20 --variants fast
  ;;
precision)
  # What float32 products cost the physics against the GPU's TF32 default (`fast+highest`), and
  # how far MJX on the GPU drifts from CPU MuJoCo: `fidelity` (float32) and `fast` (TF32).
  run precision_bring_ball 130 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast fast+highest
  run precision_door 170 python -m benchmarks.physics_sweep --env door --model-dir "$M/door" \
    --num-envs 8192 --steps 20 --variants fast fast+highest
  run gpu_fidelity 120 python -m envs.bring_ball.fidelity --model-dir "$M/bring_ball" \
    --num-envs 8 --steps 100 --cpu-envs 4
  # And bring_ball's cap of 8 contacts (`fast` since 2026-12-17) against its former 16.
  run bring_ball_cap16 120 python -m benchmarks.physics_sweep --model-dir "$M/bring_ball" \
    --num-envs 16384 --steps 50 --variants fast fast+cap16
  ;;
reproduce)
  # The three agents x 3 seeds side by side for REPRO_TRAIN_S seconds of training each, then the
  # figures, the table, the physics check and each run's video (rendered with EGL); the
  # checkpoints (replay buffers: GBs) are dropped, each run's networks packed apart
  # (LOGDIR/networks_RUN.tgz, some MB each) and the rest into one archive
  # (LOGDIR/repro_ENV.tgz), so that a copy of LOGDIR only two folders deep keeps all of it.
  # REPRO_LIMIT_S (default 570) bounds the command, compiles and videos included; the archive
  # step after it needs some seconds of the 10-minute slot too. REPRO_TRAIN_S: training seconds
  # per agent; REPRO_AGENTS: the agents (default all three), e.g. "options-chain" for one longer run.
  env=${3:-bring_ball}
  # shellcheck disable=SC2086  # CHAPTER4_RUN is a list of arguments
  MUJOCO_GL=egl run "reproduce_$env" "${REPRO_LIMIT_S:-570}" python -m experiments.reproduce \
    --env "$env" --agents ${REPRO_AGENTS:-options-chain option-critic sac} \
    --time-limit "${REPRO_TRAIN_S:-180}" --out "$logs/repro_$env" --models "$M" \
    --checkpoint-every 1000000 --no-tensorboard --video $CHAPTER4_RUN
  if [ -d "$logs/repro_$env" ]; then
    pack_networks "$logs" "repro_$env" "$logs/networks"
    tar czf "$logs/repro_$env.tgz" --exclude=checkpoints --exclude=networks -C "$logs" \
      "repro_$env" && rm -rf "${logs:?}/repro_$env"
  fi
  ;;
long)
  # One run longer than a slot, over several invocations on a host whose disk keeps the run
  # folder (LONG_DIR, default runs/long) between them: each resumes the run found there with a
  # checkpoint (or starts it) and trains until the run's total training time reaches LONG_CALL
  # x LONG_SLOT_S seconds (call 1, 2, ...), checkpointing every 50 chunks; at its time limit it
  # gets a Ctrl-C (which checkpoints the chunk in flight) before it is killed. The time limit
  # ends the run, not its step count: 10^9 per seed unless LONG_ARGS gives --total-steps.
  # The call with LONG_LAST=1 then evaluates the last checkpoint again, in commands of their
  # own (`experiments.evaluate`, LONG_EVAL_S seconds each, default 150): the video, and the
  # reference physics' check, so that a slow compile there costs no training (the training's
  # own evaluation at its end may be cut by the time limit). The run's record (metrics,
  # evaluations, figures, video; not the checkpoints, GBs of replay buffers) comes back in
  # LOGDIR/long_ENV.tgz after every call, its networks in LOGDIR/networks_RUN.tgz
  # (`experiments.evaluate` runs on them elsewhere: video, other physics).
  # LONG_ENV (bring_ball), LONG_AGENT (options-chain); LONG_ARGS replaces the run's settings
  # (the `gpu` preset and CHAPTER4_RUN, as `reproduce`); a folder keeps one run's settings, and
  # a call with other LONG_ARGS is refused there (give it a LONG_DIR of its own). A call can
  # last LONG_LIMIT_S + 60 s (the Ctrl-C's grace before the kill) and the archives' packing
  # after that: give the invocation LONG_LIMIT_S + 90 s or more, or it is cut before the
  # archives are written.
  # The door's compile took 73-98 s on one H100: at LONG_LIMIT_S - LONG_SLOT_S of 110 s or
  # less the limit, not --time-limit, stops its training (and its evaluation); give it 120 s
  # or more (with LONG_LAST=1 the limit is 2 x LONG_EVAL_S shorter: count that too).
  env=${LONG_ENV:-bring_ball}
  dir=${LONG_DIR:-runs/long}/${env}__${LONG_AGENT:-options-chain}
  args=${LONG_ARGS:---preset gpu $CHAPTER4_RUN}
  where=(--out "$dir")
  found=$(ls -d "$dir"/*/checkpoints/*/ 2>/dev/null | head -1)
  if [ -n "$found" ]; then
    # A resume takes the run's own settings, so a call with other LONG_ARGS would go on with
    # the run found there, not the one asked for: refused (the folder records its settings).
    if [ -f "$dir/long_args" ] && [ "$(cat "$dir/long_args")" != "$args" ]; then
      echo "long: $dir holds a run of other settings ($(cat "$dir/long_args")), not" \
        "LONG_ARGS=$args: give another LONG_DIR or remove it" >&2
      exit 2
    fi
    where=(--resume "${found%/checkpoints/*}")
  elif [ -d "$dir" ]; then
    rm -rf "$dir"  # a start that died before its first checkpoint: start again
  fi
  mkdir -p "$dir" && printf '%s' "$args" > "$dir/long_args"
  # The env's reference physics (checked after training) and its default (what it trains under
  # without --physics: experiments/<env>.py); a run trained under its reference is not checked.
  case $env in
  bring_ball) check=fidelity trained=fidelity ;;
  door) check=thesis trained=fast ;;
  *) check= trained= ;;
  esac
  given=' --physics ([^ ]+) '
  [[ " $args " =~ $given ]] && trained=${BASH_REMATCH[1]}
  [ "$trained" = "$check" ] && check=
  # The call's commands end by LONG_LIMIT_S; in the last call the two evaluations take their
  # share of it from the training's.
  limit=${LONG_LIMIT_S:-530} eval_s=${LONG_EVAL_S:-150}
  [ "${LONG_LAST:-0}" = 1 ] && limit=$(( limit - 2 * eval_s ))
  if (( limit <= 0 )); then
    echo "long: LONG_LIMIT_S ($LONG_LIMIT_S) leaves no time after 2 x LONG_EVAL_S ($eval_s)" >&2
    exit 2
  fi
  status=0
  # shellcheck disable=SC2086  # args is a list of arguments
  STOP_SIGNAL=INT MUJOCO_GL=egl run "long_$env" "$limit" python -m "experiments.$env" \
    --agent "${LONG_AGENT:-options-chain}" --models "$M" --no-tensorboard \
    --time-limit $(( ${LONG_CALL:-1} * ${LONG_SLOT_S:-420} )) --checkpoint-every 50 \
    --total-steps 1000000000 $args "${where[@]}" || status=$?
  [ "$status" = 130 ] && status=0  # stopped by the time limit's Ctrl-C, after a checkpoint
  found=$(ls -d "$dir"/*/ 2>/dev/null | head -1)
  if [ "${LONG_LAST:-0}" = 1 ] && [ -n "$found" ]; then
    MUJOCO_GL=egl run "long_${env}_video" "$eval_s" python -m experiments.evaluate \
      "$found" --models "$M" --video || status=$?
    if [ -n "$check" ]; then
      run "long_${env}_$check" "$eval_s" python -m experiments.evaluate "$found" \
        --models "$M" --physics "$check" || status=$?
    fi
  fi
  if [ -n "$found" ]; then
    tar czf "$logs/long_$env.tgz" --exclude=checkpoints --exclude=networks -C "$dir" .
    pack_networks "$dir" . "$logs/networks"
  fi
  exit "$status"
  ;;
*)
  echo "unknown group $group (goals, peer, agents, scale, probes, fidelity, timestep, linesearch, xla, graphs, triage, profile, precision, reproduce, long)" >&2
  exit 2
  ;;
esac
