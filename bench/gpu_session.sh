#!/usr/bin/env bash
# One device-tool call that runs the GPU measurements docs/benchmarks.md still lacks, stage by
# stage, each result written under $OUT as soon as it exists (the GPU is shared and a call can be
# taken back mid-run): $OUT/summary.txt, and everything else in $OUT/r.tgz (the device tool returns
# only a few files). Run from the repository root on the device machine, carrying .whl/:
#
#   ONLY="warm cold_fast cold" MAXS=540 bash bench/gpu_session.sh
#
# On a warm machine /tmp/runs and the /tmp/cc_* caches survive the previous call: set TAG to a new
# suffix for the run names and caches, or a second call finds its runs already there.
#
# Stages (ONLY picks them, in this order; MAXS stops starting new ones after that many seconds):
#   launch         bench.launch_overhead: imports and the accelerator's start, before train.py's run
#   warm           imports and the first CUDA context, so that the cold stages time compilation
#                  rather than a cold disk
#   cold_fast      issue 3's goal: train.py, 1M RE-TD3 steps at 4096 envs, empty compile cache,
#                  --fast-compile; the whole process timed from the shell
#   cold_fast_r2, cold_fast_r3   cold_fast twice more, each on an empty cache of its own (the spread)
#   cold           the same without --fast-compile
#   warm_cache     cold_fast again on the cache cold_fast filled
#   cold_fast_at0  cold_fast with XLA_FLAGS=--xla_gpu_autotune_level=0
#   cold_fast_par  cold_fast with XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16
#   cold_fast_o1   cold_fast with XLA_FLAGS=--xla_backend_optimization_level=1 (LLVM's codegen level)
#   cold_fast_o0   the same at level 0
#   cold_fast_noasm  cold_fast with XLA_FLAGS=--xla_gpu_disable_gpuasm_optimizations=true (ptxas -O0)
#   cold_fast_o0_noasm  both
#   xla_prof       bench.compile_time with XLA's pass and compiler timers logged (--fast-compile's
#                  option as XLA_FLAGS), summed for the chunk by bench.xla_pass_times
#   brax_sac       bench.brax_peer --algo sac at issue 6's matched settings, 5M steps
#   brax_sac_conc  the same with XLA_FLAGS giving Brax the concurrent CUDA graphs our chunks compile with
#   ours_retd3, ours_td3, ours_sac   bench/train_throughput.py at the same settings, 2M steps
#   ct_default     bench.compile_time (compile and run times of init, the chunk, the evaluation)
#   ct_cmdbuf_while  the same with XLA's command buffers (CUDA graphs) extended to while loops and
#                  conditionals, which XLA otherwise runs from the host, one iteration at a time
#   ct_cmdbuf_off  the same with command buffers off
#   ours_retd3_overlap  ours_retd3 with --overlap-learning (the updates beside the env step)
#   ours_prof_overlap   ours_prof with --overlap-learning, and XLA's optimised HLO of the chunk, with the lines
#                  that show where the schedule puts the learner's cond
#   ours_prof      bench.profile_chunk: one RE-TD3 chunk under jax.profiler, kernels per phase
#   brax_prof      bench.brax_peer --algo sac with one training epoch under jax.profiler, the same summary,
#                  its kernels put in phases through XLA's HLO dump (give it STAGE_LIMIT=420 or so)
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
TAG=${TAG:-}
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
  grep -E "compiled the training chunk|wall clock|before the run|final eval|sequential|overlapped|x Brax|env steps/s|second run|profiled|chunk .* ms" "$R/$name.log" | tail -8 >>"$SUMMARY"
  if [[ -f "/tmp/runs/$name$TAG/summary.json" ]]; then cp "/tmp/runs/$name$TAG/summary.json" "$R/$name.summary.json"; fi
  tar czf "$OUT/r.tgz.part" -C "$R" . && mv "$OUT/r.tgz.part" "$OUT/r.tgz"
}

nvidia-smi -L >>"$SUMMARY" 2>&1
stage launch "$PY" -m bench.launch_overhead --repeats 2 --json "$R/launch_overhead.json"
stage warm "$PY" -c "import jax, mujoco, mujoco.mjx, brax, flax, optax, orbax.checkpoint; import retd3_jax.runner; print(jax.devices(), jax.numpy.ones(3).sum())"
stage cold_fast "${TRAIN_1M[@]}" --fast-compile --compile-cache /tmp/cc_fast$TAG --run-name cold_fast$TAG
for r in 2 3; do
  stage "cold_fast_r$r" "${TRAIN_1M[@]}" --fast-compile --compile-cache "/tmp/cc_fast_r$r$TAG" --run-name "cold_fast_r$r$TAG"
done
stage cold "${TRAIN_1M[@]}" --compile-cache /tmp/cc_default$TAG --run-name cold$TAG
stage warm_cache "${TRAIN_1M[@]}" --fast-compile --compile-cache /tmp/cc_fast$TAG --run-name warm_cache$TAG
for variant in "at0 --xla_gpu_autotune_level=0" "par --xla_gpu_force_compilation_parallelism=16" \
               "o1 --xla_backend_optimization_level=1" "o0 --xla_backend_optimization_level=0" \
               "noasm --xla_gpu_disable_gpuasm_optimizations=true" \
               "o0_noasm --xla_backend_optimization_level=0 --xla_gpu_disable_gpuasm_optimizations=true"; do
  suffix=${variant%% *}
  stage "cold_fast_$suffix" env XLA_FLAGS="${variant#* }" "${TRAIN_1M[@]}" --fast-compile \
    --compile-cache "/tmp/cc_$suffix$TAG" --run-name "cold_fast_$suffix$TAG"
done
stage xla_prof env TF_CPP_MIN_LOG_LEVEL=0 XLA_FLAGS=--xla_gpu_enable_triton_gemm=false \
  TF_CPP_VMODULE=hlo_pass_pipeline=1,gpu_compiler=1,nvptx_compiler=1,compile_module_to_llvm_ir=1,gemm_fusion_autotuner=1 \
  "$PY" -m bench.compile_time --num-envs "$NUM_ENVS" --seeds 0 --json "$R/compile_time.json"
if [[ -s "$R/xla_prof.log" ]]; then
  "$PY" -m bench.xla_pass_times "$R/xla_prof.log" --module jit_multi_chunk --top 30 --json "$R/xla_passes.json" \
    >"$R/xla_passes.txt" 2>&1 && head -45 "$R/xla_passes.txt" >>"$SUMMARY"
  gzip -f "$R/xla_prof.log"
fi
CT=("$PY" -m bench.compile_time --num-envs "$NUM_ENVS" --seeds 0)
stage ct_default "${CT[@]}" --json "$R/ct_default.json"
stage ct_cmdbuf_while env XLA_FLAGS=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL \
  "${CT[@]}" --json "$R/ct_cmdbuf_while.json"
stage ct_cmdbuf_off env XLA_FLAGS=--xla_gpu_enable_command_buffer= "${CT[@]}" --json "$R/ct_cmdbuf_off.json"
stage ours_retd3_overlap "$PY" bench/train_throughput.py --algo retd3 --num-envs 4096 --total-steps 2000000 \
  --eval-every 1000000 --overlap-learning --json "$R/ours_retd3_overlap.json"
stage ours_prof_overlap env XLA_FLAGS="--xla_dump_to=/tmp/hlo_overlap$TAG --xla_dump_hlo_as_text --xla_dump_hlo_module_re=multi_chunk" \
  "$PY" -m bench.profile_chunk --algo retd3 --num-envs 4096 --overlap-learning --json "$R/ours_prof_overlap.json"
if compgen -G "/tmp/hlo_overlap$TAG/*after_optimizations.txt" >/dev/null; then  # where the schedule puts the learner's cond
  for f in /tmp/hlo_overlap$TAG/*after_optimizations.txt; do
    grep -nE "conditional\(|^ROOT|while\(" "$f" | cut -c1-400 >"$R/overlap_schedule_$(basename "$f")"
    gzip -c "$f" >"$R/$(basename "$f").gz"
  done
  tar czf "$OUT/r.tgz.part" -C "$R" . && mv "$OUT/r.tgz.part" "$OUT/r.tgz"
fi
BRAX_SAC=("$PY" -m bench.brax_peer --algo sac --num-envs 4096 --batch-size 4096 --updates-per-step 16)  # issue 6's matched settings
stage brax_sac "${BRAX_SAC[@]}" --total-steps 5e6 --num-evals 10 --json "$R/brax_sac.json"
stage brax_sac_conc env XLA_FLAGS=--xla_gpu_command_buffer_scheduling_mode=CONCURRENT \
  "${BRAX_SAC[@]}" --total-steps 5e6 --num-evals 10 --json "$R/brax_sac_conc.json"
for algo in retd3 td3 sac; do
  stage "ours_$algo" "$PY" bench/train_throughput.py --algo "$algo" --num-envs 4096 --total-steps 2000000 \
    --eval-every 1000000 --json "$R/ours_$algo.json"
done
stage ours_prof "$PY" -m bench.profile_chunk --algo retd3 --num-envs 4096 --json "$R/ours_prof.json"
stage brax_prof "${BRAX_SAC[@]}" --total-steps 1.5e6 --num-evals 6 --profile-report 4 --profile-json "$R/brax_prof.json" \
  --hlo-dump "/tmp/brax_hlo$TAG" --json "$R/brax_prof_run.json"
stage uc "$PY" -m bench.update_cost --batch-size 4096 --updates 16 --repeats 5 \
  --learners retd3 retd3_draw_in_loop sac sac_draw_in_loop td3 brax_sac --json "$R/update_cost.json"
stage env_prof "$PY" -m bench.env_throughput --num-envs 4096 --steps 100 --repeats 3 --variant-envs 4096 \
  --profile-envs 4096 --compile-workers 12 --json "$R/env_throughput.json"
stage brax_ppo "$PY" -m bench.brax_peer --algo ppo --num-envs 4096 --total-steps 1e7 --num-evals 10 --json "$R/brax_ppo.json"
stage ours_ppo "$PY" bench/train_throughput.py --algo ppo --num-envs 4096 --total-steps 10000000 --eval-every 1000000 \
  --json "$R/ours_ppo.json"
echo "done after $(( $(date +%s) - START )) s" | tee -a "$SUMMARY"
