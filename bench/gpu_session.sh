#!/usr/bin/env bash
# One device-tool call that runs the GPU measurements docs/benchmarks.md still lacks, stage by
# stage, each result written under $OUT as soon as it exists (the GPU is shared and a call can be
# taken back mid-run): $OUT/summary.txt, and everything else in $OUT/r.tgz (the device tool returns
# only a few files). Run from the repository root on the device machine, carrying .whl/:
#
#   ONLY="warm cold_fast cold" MAXS=540 bash bench/gpu_session.sh
#
# Stages (ONLY picks them, in this order; MAXS stops starting new ones after that many seconds):
#   launch         bench.launch_overhead: imports and the accelerator's start, before train.py's run
#   warm           imports and the first CUDA context, so that the cold stages time compilation
#                  rather than a cold disk
#   cold_fast      issue 3's goal: train.py, 1M RE-TD3 steps at 4096 envs, empty compile cache,
#                  --fast-compile; the whole process timed from the shell
#   cold           the same without --fast-compile
#   warm_cache     cold_fast again on the cache cold_fast filled
#   cold_fast_at0  cold_fast with XLA_FLAGS=--xla_gpu_autotune_level=0
#   cold_fast_par  cold_fast with XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16
#   uc             bench.update_cost: ours (with the draw-in-loop variants) beside Brax SAC's update
#   env_prof       bench.env_throughput at 4096 envs with its variants and profile
#   brax_ppo       bench.brax_peer --algo ppo, 10M steps at 4096 envs
#   ours_ppo       our PPO, same envs and steps
set -u
OUT=${OUT:-out}
ONLY=${ONLY:-"warm cold_fast cold"}
MAXS=${MAXS:-540}
PY=${PYTHON:-python3}  # the interpreter; the device machine has python3
R="$OUT/r"
mkdir -p "$R"
START=$(date +%s)
SUMMARY="$OUT/summary.txt"

if [[ -z ${SKIP_INSTALL:-} ]]; then  # SKIP_INSTALL=1 where mujoco and brax are installed already
"$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl/*.whl \
  >"$R/pip.log" 2>&1 || { echo "wheel install failed" | tee -a "$SUMMARY"; exit 3; }
export PYTHONPATH=/tmp/site:$PWD
fi

NUM_ENVS=${NUM_ENVS:-4096}   # smaller only to try the script on a CPU
STEPS=${STEPS:-1000000}
TRAIN_1M=("$PY" train.py --num-envs "$NUM_ENVS" --total-steps "$STEPS" --eval-every "$STEPS" --eval-episodes 2
          --checkpoint-every 1000000000 --no-progress --logdir /tmp/runs)

stage() {  # stage NAME COMMAND...: run if picked and time is left; log, time and keep its result
  local name=$1; shift
  [[ " $ONLY " == *" $name "* ]] || return 0
  local elapsed=$(( $(date +%s) - START ))
  if (( elapsed > MAXS )); then echo "$name: skipped, $elapsed s elapsed" | tee -a "$SUMMARY"; return 0; fi
  local t0 t1 rc
  t0=$(date +%s.%N)
  timeout "${STAGE_LIMIT:-240}" "$@" >"$R/$name.log" 2>&1
  rc=$?
  t1=$(date +%s.%N)
  awk -v n="$name" -v rc="$rc" -v a="$t0" -v b="$t1" 'BEGIN { printf "%s: rc %d, process %.1f s\n", n, rc, b - a }' | tee -a "$SUMMARY"
  grep -E "compiled the training chunk|wall clock|before the run|final eval|sequential|overlapped|x Brax|env steps/s" "$R/$name.log" | tail -8 >>"$SUMMARY"
  if [[ -f "/tmp/runs/$name/summary.json" ]]; then cp "/tmp/runs/$name/summary.json" "$R/$name.summary.json"; fi
  tar czf "$OUT/r.tgz.part" -C "$R" . && mv "$OUT/r.tgz.part" "$OUT/r.tgz"
}

nvidia-smi -L >>"$SUMMARY" 2>&1
stage launch "$PY" -m bench.launch_overhead --repeats 2 --json "$R/launch_overhead.json"
stage warm "$PY" -c "import jax, mujoco, mujoco.mjx, brax, flax, optax, orbax.checkpoint; import retd3_jax.runner; print(jax.devices(), jax.numpy.ones(3).sum())"
stage cold_fast "${TRAIN_1M[@]}" --fast-compile --compile-cache /tmp/cc_fast --run-name cold_fast
stage cold "${TRAIN_1M[@]}" --compile-cache /tmp/cc_default --run-name cold
stage warm_cache "${TRAIN_1M[@]}" --fast-compile --compile-cache /tmp/cc_fast --run-name warm_cache
stage cold_fast_at0 env XLA_FLAGS=--xla_gpu_autotune_level=0 "${TRAIN_1M[@]}" --fast-compile --compile-cache /tmp/cc_at0 --run-name cold_fast_at0
stage cold_fast_par env XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16 "${TRAIN_1M[@]}" --fast-compile --compile-cache /tmp/cc_par --run-name cold_fast_par
stage uc "$PY" -m bench.update_cost --batch-size 4096 --updates 16 --repeats 5 \
  --learners retd3 retd3_draw_in_loop sac sac_draw_in_loop td3 brax_sac --json "$R/update_cost.json"
stage env_prof "$PY" -m bench.env_throughput --num-envs 4096 --steps 100 --repeats 3 --variant-envs 4096 \
  --profile-envs 4096 --compile-workers 12 --json "$R/env_throughput.json"
stage brax_ppo "$PY" -m bench.brax_peer --algo ppo --num-envs 4096 --total-steps 1e7 --num-evals 10 --json "$R/brax_ppo.json"
stage ours_ppo "$PY" bench/train_throughput.py --algo ppo --num-envs 4096 --total-steps 10000000 --eval-every 1000000 \
  --json "$R/ours_ppo.json"
echo "done after $(( $(date +%s) - START )) s" | tee -a "$SUMMARY"
