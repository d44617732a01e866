#!/usr/bin/env bash
# The GPU measurements the open issues owe, in calls that each fit one `device` run (<= 10 min).
#
# Stage the wheels and the precompiled kernels first (`bash benchmarks/stage_device.sh` here prints the
# calls that carry them; docs/benchmarks.md, *Owed measurements*), then on the warm machine:
#   bash benchmarks/gpu_suite.sh fused        # issue 3: fused solver (cold start, throughput, kernel times), GPU tests
#   bash benchmarks/gpu_suite.sh table        # issue 4: the table solver on the card: its GPU tests, block sizes, ncu
#   bash benchmarks/gpu_suite.sh levels       # issue 4: the level-parallel solver: launch cost, Ant epochs vs fused, tests
#   bash benchmarks/gpu_suite.sh segments     # issue 4: the level solver's segments vs fused (Ant, Humanoid), then
#                                             a thread per body and 4 / 16 threads per block (Ant), ~6 min
#   bash benchmarks/gpu_suite.sh levels_blocks  # issue 4: the level-parallel solver's block size: SHAC epochs vs fused
#                                             (BLOCKS="4 2 1", ENV=ant, EPOCHS=40, FUSED=1, LIMIT=150 per run,
#                                             SEGMENTS="true": "true false" adds the thread-per-body variant)
#   bash benchmarks/gpu_suite.sh fused_levels # issue 4: the generated level kernels (shared code, and a path per
#                                             segment) against the level solver: GPU tests, then SHAC epochs of
#                                             the three on one card (ENVS=ant: 40 epochs, ENVS=humanoid: 12; ~4 min each)
#   bash benchmarks/gpu_suite.sh profile ENV  # where an epoch's time goes (phases, top ops), SHAC and SHAC-ASAM
#                                             (ENV_KWARGS='{"solver": "levels"}': the env's options; OPTS="adam")
#   bash benchmarks/gpu_suite.sh blocks       # issue 3: raw throughput and kernel times per CUDA block size
#   bash benchmarks/gpu_suite.sh fastmath     # issue 4: the fused kernel with --use_fast_math: speed, and its GPU test
#   bash benchmarks/gpu_suite.sh graph        # issue 3: CUDA-graph capture of a window: does it work, what it gains
#   bash benchmarks/gpu_suite.sh window       # issue 3: the trainer's window in a CUDA graph: GPU tests, then Ant epoch times
#   bash benchmarks/gpu_suite.sh train_ant 400  # issue 4: SHAC on Ant, 3 seeds at once, time-limited
#   bash benchmarks/gpu_suite.sh throughput   # issue 3: env-steps/s, all envs, 64..4096 worlds
#   bash benchmarks/gpu_suite.sh epochs       # issue 5: time per epoch SHAC / SHAC-ASAM / LookSAM (10-epoch means),
#                                             eager critic fit and CUDA-graph replay (GRAPHS=off: eager only)
#   bash benchmarks/gpu_suite.sh train ant 380 [EPOCHS]  # issue 4/6: 3 seeds x {SHAC, SHAC-ASAM, PPO}, time-limited
#                                             (ENV may be a comma list, e.g. ant,humanoid: all runs at once;
#                                             ALGOS="shac asam looksam ppo" adds LookSAM-ASAM; SEEDS="0 1 2";
#                                             MPS=1 shares the GPU's SMs between the runs; SHAC_ARGS="..."
#                                             adds options to the SHAC / SHAC-ASAM runs)
#                                             BG=1 starts the runs detached (`setsid -f`) and returns at once; then
#   bash benchmarks/gpu_suite.sh poll 300                # waits <= 300 s while they run, prints their progress and packs
#                                             runs/ (checkpoints included) into $OUT/ENV_runs.tar.gz: a machine taken
#                                             back loses only what came after the last poll
#   bash benchmarks/gpu_suite.sh study ant [ROLLOUTS]    # issue 6: sweeps + sharpness + report on the trained policies
#   bash benchmarks/gpu_suite.sh study_rho ant [ROLLOUTS] # issue 6: noise sweep + sharpness of the rho sweep (ALGOS="asam0.25 ..." train)
# Optional, to skip NVRTC on the device: `python benchmarks/precompile_cuda.py --envs ant humanoid hopper
# cheetah --cache .warp-cache` here, carry .warp-cache with p1, and `export WARP_CACHE_PATH=$PWD/.warp-cache`.
# The block-size variants for `blocks` (`precompile_cuda.py --envs ant humanoid --block-dims 16 32 64` and
# `--envs humanoid --block-dims 8`, `--cache .warp-cache-blocks`; ~15 min here, ~19 MB) do not fit beside p1:
# split them by env (`.warp-cache-blocks-ant`, ~6 MB, `-humanoid`, ~13 MB), carry each beside a later part
# and `cp -r .warp-cache-blocks-*/* .warp-cache/` there.
# Results go to $OUT (what the device tool brings back); runs/ is git-ignored, so it survives
# between calls while the machine is warm and `train` resumes where it stopped. To continue runs in a
# later session (a fresh machine): unpack the returned ENV_runs.tar.gz in the repo root here (it holds
# the checkpoints, last.pt included), carry `runs` in a call, and rerun `train` with the same arguments.
# Time limits: `--time-limit-s` counts training epochs only (start-up and evaluations come on top);
# the outer `timeout` sends SIGTERM, on which a trainer finishes its epoch, evaluates, checkpoints and
# writes its summary, so a run stopped by it loses nothing.
set -uo pipefail
export PYTHONPATH=/tmp/site:$PWD OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
OUT=${OUT:-/tmp/gpu_out}; mkdir -p "$OUT" runs
what=${1:?usage: gpu_suite.sh throughput|epochs|train ENV SECONDS|study ENV}
args=()
median_epochs() {  # median_epochs RUN_DIR...: each training run's median epoch time (from epoch 5)
  local d
  for d in "$@"; do
    python -c "import statistics,sys; v=[float(l.split(',')[1]) for l in open(sys.argv[1])]; print(sys.argv[1].split('/')[-5], 'median epoch (from epoch 5)', round(statistics.median(v[5:]), 4), 'epochs', len(v))" "$d"/logs/*/scalars/epoch_time_s.csv
  done
}
add_policy() {  # add_policy LABEL RUN: "--policy LABEL=runs/RUN_s0/...,runs/RUN_s1/..." onto args, if any
  local ps; ps=$(ls runs/"$2"_s*/checkpoints/best_policy.pt 2>/dev/null | paste -sd, -)
  [ -n "$ps" ] && args+=(--policy "$1=$ps")
}
case "$what" in
  table)  # issue 4: the table-driven solver (solver="table") on the card (precompile_cuda.py --table skips NVRTC):
          # its GPU tests, its kernel times per CUDA block size (a launch parameter: no extra compile), and
          # Nsight Compute on its Ant kernel (the sections of the session-16 profile of the fused kernel)
    timeout 200 python -m pytest -q -m gpu tests -p no:cacheprovider -k "cuda_matches_cpu or table" 2>&1 | tail -3
    timeout 120 python benchmarks/solver_agreement.py --envs ant humanoid --solvers fused table --device cuda:0 \
      2>&1 | grep "^{" | tee "$OUT/solver_agreement.jsonl"
    timeout 150 python benchmarks/env_throughput.py --envs ant humanoid --solvers table --num-envs 64 \
      --block-dims 0 8 32 --raw-only --kernel-times --repeats 3 --device cuda:0 --out "$OUT/tp_table_blocks.json" \
      2>&1 | grep "^| "
    timeout 200 "${NCU:-/usr/local/cuda/bin/ncu}" --kernel-name regex:table_step --launch-skip 2 --launch-count 2 --section WarpStateStats \
      --section SchedulerStats --section Occupancy --section LaunchStats --section SpeedOfLight \
      --section MemoryWorkloadAnalysis --section ComputeWorkloadAnalysis \
      python benchmarks/kernel_profile.py --env ant --num-envs 64 --solver table > "$OUT/ncu_table_ant.txt" 2>&1
    grep -i "stall\|IPC\|Hit Rate\|Duration" "$OUT/ncu_table_ant.txt" | head -30 ;;
  levels)  # issue 4: the level-parallel solver (solver="levels"; precompile_cuda.py --levels skips NVRTC): what a
           # launch costs in a CUDA graph, 60-epoch Ant SHAC runs with it and with the fused solver (median
           # epoch time, window graph on), its GPU tests, then eager kernel throughput
    timeout 90 python benchmarks/graph_node_latency.py --kernels 200 --threads 64 576 1408 \
      --out "$OUT/graph_node_latency.json" 2>&1 | grep "^{"
    C="--env ant --seed 0 --device cuda:0 --epochs ${EPOCHS:-60} --eval-interval 0 --checkpoint-interval 1000 --progress-bar false"
    timeout 200 python examples/train_shac.py $C --env-kwargs '{"solver": "levels"}' --out "$OUT/e_levels" 2>&1 | tail -2
    timeout 120 python examples/train_shac.py $C --out "$OUT/e_fused" 2>&1 | tail -2
    median_epochs "$OUT"/e_levels "$OUT"/e_fused
    rm -rf "$OUT"/e_*/checkpoints; tar czf "$OUT/levels_runs.tar.gz" -C "$OUT" e_levels e_fused && rm -rf "$OUT"/e_levels "$OUT"/e_fused
    timeout 200 python -m pytest -q -m gpu tests -p no:cacheprovider -k "levels" 2>&1 | tail -3
    timeout 120 python benchmarks/env_throughput.py --envs ant humanoid --solvers levels fused --num-envs 64 \
      --raw-only --repeats 3 --device cuda:0 --out "$OUT/tp_levels.json" 2>&1 | grep "^| " ;;
  segments)  # issue 4: the level solver's thread per segment (its default since session 21) against the fused
             # solver, Ant (40 epochs) then Humanoid (12), then on the same card a thread per body and the
             # segments at 4 and 16 threads per block (Ant); each part's median epochs print as it ends
    mkdir -p "$OUT/ant" "$OUT/humanoid" "$OUT/ant_perbody" "$OUT/ant_blocks"
    OUT="$OUT/ant" SEGMENTS=true BLOCKS=8 LIMIT=120 bash "$0" levels_blocks
    OUT="$OUT/humanoid" ENV=humanoid EPOCHS=12 SEGMENTS=true BLOCKS=8 LIMIT=150 bash "$0" levels_blocks
    OUT="$OUT/ant_perbody" SEGMENTS="false" BLOCKS=8 FUSED=0 LIMIT=120 bash "$0" levels_blocks
    OUT="$OUT/ant_blocks" SEGMENTS="true" BLOCKS="4 16" FUSED=0 LIMIT=120 bash "$0" levels_blocks ;;
  levels_blocks)  # issue 4: the level-parallel solver's CUDA block size (BLOCKS, default "4 2 1"): SHAC epochs
                  # (window graph on) of ENV (default ant) against the fused solver's (FUSED=0: not that run),
                  # EPOCHS (default 40) each, LIMIT (default 150) seconds per run; SEGMENTS="true false"
                  # also runs the thread-per-body variant (solver_options segments=false, e_levels_perbody_b*)
    C="--env ${ENV:-ant} --seed 0 --device cuda:0 --epochs ${EPOCHS:-40} --eval-interval 0 --checkpoint-interval 1000 --progress-bar false"
    for S in ${SEGMENTS:-true}; do for B in ${BLOCKS:-4 2 1}; do
      D="$OUT/e_levels_b$B"; [ "$S" = true ] || D="$OUT/e_levels_perbody_b$B"
      timeout "${LIMIT:-150}" python examples/train_shac.py $C \
        --env-kwargs "{\"solver\": \"levels\", \"solver_options\": {\"block_dim\": $B, \"segments\": $S}}" \
        --out "$D" > /dev/null 2>&1
    done; done
    [ "${FUSED:-1}" = 1 ] && timeout "${LIMIT:-150}" python examples/train_shac.py $C --out "$OUT/e_fused" > /dev/null 2>&1
    median_epochs "$OUT"/e_*
    rm -rf "$OUT"/e_*/checkpoints; tar czf "$OUT/levels_blocks_runs.tar.gz" -C "$OUT" $(cd "$OUT" && ls -d e_*) && rm -rf "$OUT"/e_* ;;
  fused_levels)  # issue 4: solver="fused_levels" (the fused solver's generated code per segment level, shared
                 # code) against solver="levels", and for the robots in PER_SEGMENT (default "ant") fused_levels with
                 # a code path per segment: SHAC epochs with the window graph at 8 threads per block, ENVS (default
                 # "ant humanoid"; 40 Ant epochs, 12 Humanoid), LIMIT (default 150) s per run; first its GPU tests
                 # (TESTS=0: not). ~3-4 min per robot. LEAVES=1 adds one down launch per substep
                 # (solver_options down="leaves"), LEVELS=0 drops the level solver, BASE=0 down="levels",
                 # FAST_MATH=1 adds both layouts built with --use_fast_math (FAST_MATH=leaves: down="leaves")
    [ "${TESTS:-1}" = 0 ] || timeout 240 python -m pytest -q -m gpu tests/test_gpu.py -k fused_levels \
      -p no:cacheprovider -rf 2>&1 | tail -5
    for E in ${ENVS:-ant humanoid}; do
      N=40; [ "$E" = humanoid ] && N=12
      C="--env $E --seed 0 --device cuda:0 --epochs $N --eval-interval 0 --checkpoint-interval 1000 --progress-bar false"
      VS=()
      [ "${BASE:-1}" = 1 ] && VS+=('fused_levels|{"solver": "fused_levels"}')  # BASE=0: not down="levels"
      [ "${LEVELS:-1}" = 1 ] && VS+=('levels|{"solver": "levels"}')  # LEVELS=0: not the level solver
      [ "${LEAVES:-0}" = 1 ] && VS+=('fused_levels_leaves|{"solver": "fused_levels", "solver_options": {"down": "leaves"}}')
      # FAST_MATH=1: both layouts built with --use_fast_math as well; FAST_MATH=leaves: down="leaves" only
      [ "${FAST_MATH:-0}" = 1 ] && VS+=('fused_levels_fm|{"solver": "fused_levels", "solver_options": {"fast_math": true}}')
      case "${FAST_MATH:-0}" in 1|leaves)
        VS+=('fused_levels_leaves_fm|{"solver": "fused_levels", "solver_options": {"down": "leaves", "fast_math": true}}') ;; esac
      case " ${PER_SEGMENT:-ant} " in *" $E "*)
        VS+=('fused_levels_per_segment|{"solver": "fused_levels", "solver_options": {"shared_code": false}}') ;; esac
      for V in "${VS[@]}"; do
        timeout "${LIMIT:-150}" python examples/train_shac.py $C --env-kwargs "${V#*|}" --out "$OUT/e_${E}_${V%%|*}" \
          > /dev/null 2>&1
        median_epochs "$OUT/e_${E}_${V%%|*}"
      done
    done
    rm -rf "$OUT"/e_*/checkpoints; tar czf "$OUT/fused_levels_runs.tar.gz" -C "$OUT" $(cd "$OUT" && ls -d e_*) && rm -rf "$OUT"/e_* ;;
  fused)  # issue 3: the fused solver at 64..4096 worlds (cold start, throughput, kernel times), then the GPU tests
    timeout 120 python benchmarks/first_step_time.py --envs ant humanoid --device cuda:0 2>&1 | grep -v -i warn \
      | tee "$OUT/first_step.jsonl"
    timeout 240 python benchmarks/env_throughput.py --envs ant humanoid --solvers fused --num-envs 64 256 1024 4096 \
      --repeats 2 --kernel-times --device cuda:0 --out "$OUT/tp_fused.json" 2>&1 | grep -v -i warn | tail -12
    timeout 200 python -m pytest -q -m gpu tests -p no:cacheprovider 2>&1 | tail -3 ;;  # ~2 min on an H200
  blocks)  # issues 3-4: the fused kernel's CUDA block size at 64 worlds (0: the default build, 256 threads),
           # BLOCKS_ANT / BLOCKS_HUMANOID pick the sizes; precompile them (NVRTC, ~1 min Ant, ~3 min Humanoid
           # each; in parallel): precompile_cuda.py --envs ant humanoid --block-dims B; then the GPU test that
           # a block size leaves rewards and gradients bit-identical (TESTS=0: not the test)
    timeout 200 python benchmarks/env_throughput.py --envs ant --solvers fused --num-envs 64 \
      --block-dims ${BLOCKS_ANT:-0 16 32 64} --raw-only --kernel-times --repeats 2 --device cuda:0 \
      --out "$OUT/tp_blocks_ant.json" 2>&1 | grep -v -i warn | tail -10
    timeout 300 python benchmarks/env_throughput.py --envs humanoid --solvers fused --num-envs 64 \
      --block-dims ${BLOCKS_HUMANOID:-0 8 16 32 64} --raw-only --kernel-times --repeats 2 --device cuda:0 \
      --out "$OUT/tp_blocks_humanoid.json" 2>&1 | grep -v -i warn | tail -10
    [ "${TESTS:-1}" = 0 ] || timeout 100 python -m pytest -q -m gpu tests/test_gpu.py -k block_dim -p no:cacheprovider -rf 2>&1 | tail -5 ;;
  fastmath)  # issue 4: the fused kernel built with --use_fast_math vs the default, 64 worlds (compiles the
              # fast-math modules here: ~1 min Ant, ~3 min Humanoid), then the GPU test that compares the two
    timeout 400 python benchmarks/env_throughput.py --envs ant humanoid --solvers fused --num-envs 64 256 --fast-math \
      --raw-only --kernel-times --repeats 3 --device cuda:0 --out "$OUT/tp_fastmath.json" 2>&1 | grep -v -i warn | tail -10
    timeout 150 python -m pytest -q -m gpu tests/test_gpu.py -k fast_math -p no:cacheprovider -rf 2>&1 | tail -5 ;;
  window)  # issue 3: ActorWindow(cuda_graph=True): replayed = eager (tests), then the epoch time with it (~3 min)
    timeout 200 python -m pytest -q -m gpu tests/test_gpu.py -k "window or stream" -p no:cacheprovider -rf 2>&1 | tail -15 \
      | tee "$OUT/pytest_window.txt"
    timeout 200 python benchmarks/shac_epoch_time.py --envs ant --device cuda:0 --epochs 10 --cuda-graphs on \
      --window-graph both --out "$OUT/epoch_time_window.json" 2>&1 | grep -v -i warn | tail -9 ;;
  graph)  # issue 3: can the window be captured in a CUDA graph (raw and through TorchRL), and the gain
    timeout 400 python benchmarks/graph_capture.py --envs ant humanoid --num-envs 64 --device cuda:0 \
      --out "$OUT/graph_capture.json" 2>&1 | grep -v -i warn | tail -8 ;;
  train_ant)  # issue 4: SHAC on Ant with the fused solver, 3 seeds at once, time-limited (${2:-400} s)
    for s in 0 1 2; do
      timeout 560 python examples/train_shac.py --env ant --seed $s --device cuda:0 --out runs/ant_fused_shac_s$s \
        --time-limit-s "${2:-400}" --progress-bar false > runs/ant_fused_shac_s$s.log 2>&1 &
    done
    wait
    tar czf "$OUT/ant_fused_runs.tar.gz" --exclude='last.pt' runs/ant_fused_* ;;  # keeps best_policy.pt (small)
  throughput)
    for e in ant humanoid cartpole_swingup hopper cheetah; do
      timeout 150 python benchmarks/env_throughput.py --envs "$e" --num-envs 64 256 1024 4096 --repeats 2 \
        --device cuda:0 --out "$OUT/tp_$e.json" 2>&1 | grep -v -i warn | tail -6
    done ;;
  epochs)
    timeout 560 python benchmarks/shac_epoch_time.py --envs ant humanoid --device cuda:0 --epochs 10 --cuda-graphs "${GRAPHS:-both}" \
      --out "$OUT/epoch_time.json" 2>&1 | grep -v -i warn | tail -30 ;;  # GRAPHS=off: the eager critic fit only
  profile)
    env=${2:-ant}
    for opt in ${OPTS:-adam asam}; do
      timeout 240 python benchmarks/profile_epoch.py --env "$env" --optimizer $opt --device cuda:0 \
        ${ENV_KWARGS:+--env-kwargs "$ENV_KWARGS"} --out "$OUT/profile_${env}_$opt.json" 2>&1 | grep -v -i warn | tail -18
    done ;;
  train)  # ALGOS (default "shac asam ppo"; also "looksam", and "asamR" for SHAC-ASAM at rho R, e.g. "asam0.25
          # asam0.5 asam1.5" for the rho sweep, runs/ENV_asamR_sS) picks the algorithms, 3 seeds each;
          # ENV may be a comma list ("ant,humanoid"): every run of every env at once, one tarball per env;
          # MPS=1 starts NVIDIA's multi-process service first, so that the runs' kernels share the GPU's SMs
          # instead of time-slicing it (a latency-bound 64-world kernel uses a few SMs of 132)
    envs=${2:-ant}; secs=${3:-380}; epochs=${4:+--epochs $4}; lim="timeout -s TERM -k 60 ${LIMIT_S:-$((secs + 120))}"  # LIMIT_S: the outer limit of a resumed run
    if [ "${MPS:-0}" = 1 ]; then
      export CUDA_MPS_PIPE_DIRECTORY=/tmp/mps-pipe CUDA_MPS_LOG_DIRECTORY=/tmp/mps-log
      mkdir -p $CUDA_MPS_PIPE_DIRECTORY $CUDA_MPS_LOG_DIRECTORY
      nvidia-cuda-mps-control -d && echo "MPS started" || echo "MPS not started here (already running, or not installed: then the runs time-slice the GPU)"
    fi
    shac_args="$epochs ${SHAC_ARGS:-}"  # e.g. SHAC_ARGS="--cuda-graphs true" (SHAC and SHAC-ASAM runs only)
    for env in ${envs//,/ }; do
      common="--env $env --device cuda:0 --time-limit-s $secs --progress-bar false"
      for s in ${SEEDS:-0 1 2}; do
        for a in ${ALGOS:-shac asam ppo}; do
          case $a in
            shac) cmd="examples/train_shac.py $common $shac_args" ;;
            asam) cmd="examples/train_shac_asam.py $common $shac_args --rho 0.75" ;;
            asam[0-9]*) cmd="examples/train_shac_asam.py $common $shac_args --rho ${a#asam}" ;;  # e.g. asam0.25: the rho sweep
            looksam) cmd="examples/train_shac_asam.py $common $shac_args --rho 0.75 --optimizer looksam" ;;
            ppo) cmd="examples/train_ppo.py $common --eval-interval 10" ;;
          esac
          if [ "${BG:-0}" = 1 ]; then  # detached from this call's shell: the call returns, the run goes on
            setsid -f $lim python $cmd --seed $s --out runs/${env}_${a}_s$s > runs/${env}_${a}_s$s.log 2>&1 < /dev/null
          else
            $lim python $cmd --seed $s --out runs/${env}_${a}_s$s > runs/${env}_${a}_s$s.log 2>&1 &
          fi
        done
      done
    done
    [ "${BG:-0}" = 1 ] && { echo "started in the background; follow with: gpu_suite.sh poll SECONDS"; exit 0; }
    wait
    [ "${MPS:-0}" = 1 ] && echo quit | nvidia-cuda-mps-control 2>/dev/null
    for env in ${envs//,/ }; do
      tar czf "$OUT/${env}_runs.tar.gz" runs/${env}_*  # checkpoints included: a later session can resume
    done ;;
  poll)  # after `BG=1 ... train`: wait up to ${2:-300} s while trainers run, show progress, pack runs/ into $OUT
    t0=$(date +%s)
    while [ $(( $(date +%s) - t0 )) -lt "${2:-300}" ] && pgrep -f '^[^ ]*python[0-9.]* examples/train_' > /dev/null; do sleep 10; done
    echo "trainers still running: $(pgrep -f '^[^ ]*python[0-9.]* examples/train_' | wc -l)"
    # per run: epochs logged, epoch of the last checkpoint (what a lost machine keeps), last evaluation
    python - <<'PY'
import glob, os, torch
for d in sorted(glob.glob("runs/*/")):
    csv = glob.glob(d + "logs/*/scalars/epoch_time_s.csv")
    ev = glob.glob(d + "logs/*/scalars/eval_reward.csv")
    ck = d + "checkpoints/last.pt"
    ck_epoch = torch.load(ck, map_location="cpu", weights_only=False)["epoch"] if os.path.isfile(ck) else "-"
    logged = sum(1 for ln in open(csv[0]) if ln.strip()) if csv else 0
    last = open(ev[0]).read().split()[-1].split(",")[1] if ev and os.path.getsize(ev[0]) else "-"
    print(f"{os.path.basename(d[:-1])}: epochs logged {logged}, checkpointed {ck_epoch}, last eval {last}")
PY
    for env in $(ls -d runs/*_s[0-9]* 2>/dev/null | sed 's#runs/##; s#_.*##' | sort -u); do  # checkpoints included
      tar czf "$OUT/${env}_runs.tar.gz" --exclude='*.tmp' runs/${env}_*
    done
    ls -la "$OUT" ;;
  study_rho)  # issue 6: reward vs action noise (and the sharpness) of the rho sweep, runs/ENV_asamR_s*
    env=${2:-ant}; rollouts=${3:-100}
    for d in $(ls -d runs/${env}_asam[0-9]*_s0 2>/dev/null); do
      a=$(basename "$d"); a=${a#${env}_}; a=${a%_s0}
      add_policy "SHAC-ASAM rho ${a#asam}" "${env}_$a"
    done
    add_policy "SHAC-ASAM rho 0.75" "${env}_asam"
    add_policy SHAC "${env}_shac"
    timeout 560 python -m torchrl_shac.evaluation --env "$env" --out "$OUT/study_rho_$env" --rollouts "$rollouts" \
      --friction 0.75 --contact-factors 1 --sharpness-rho 0.5 --device cuda:0 --no-progress-bar "${args[@]}" \
      2>&1 | grep -v -i warn | tail -5
    tar czf "$OUT/study_rho_$env.tar.gz" -C "$OUT" "study_rho_$env" ;;
  study)  # every algorithm with trained policies under runs/ENV_*
    env=${2:-ant}; rollouts=${3:-100}
    declare -A label=([shac]=SHAC [asam]=SHAC-ASAM [looksam]=LookSAM-ASAM [ppo]=PPO)
    for a in shac asam looksam ppo; do add_policy "${label[$a]}" "${env}_$a"; done
    timeout 560 python -m torchrl_shac.evaluation --env "$env" --out "$OUT/study_$env" --rollouts "$rollouts" \
      --device cuda:0 --no-progress-bar "${args[@]}" 2>&1 | grep -v -i warn | tail -5
    tar czf "$OUT/study_$env.tar.gz" -C "$OUT" "study_$env" ;;
  *) echo "unknown step $what" >&2; exit 2 ;;
esac
