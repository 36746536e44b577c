#!/usr/bin/env bash
# The CPU smoke policies and NCMs re-evaluated on the GPU at 4096 envs per arm.
#   [ENVS="hopper walker2d"] [ALGOS=ppo] [SET=ncm.hidden=32] experiments/gpu/smoke_matrix_gpu.sh [LIMIT_S]
# (ENVS, ALGOS: which runs; SET: one --set override of experiments/smoke_matrix.py, as the CPU run had it;
#  RUNS: the folder under runs/ that the packed runs unpack to, e.g. RUNS=smoke-mjx for runs/smoke-mjx/*;
#  LABEL: the results folder under experiments/results/smoke/, e.g. LABEL=gpu-4096-mjx)
# Expects gpu_carry/smoke-runs.tgz: the runs under runs/smoke/ packed on the CPU host with
#   python experiments/gpu/pack_runs.py runs/smoke/* --out gpu_carry/smoke-runs.tgz
# (no transitions, no training resume state, only each run's latest checkpoint: a few MB).
# (unpacked once: a runs folder that is already there, e.g. unpacked by jobs.sh for two subsets
# that run side by side, is used as it is).
# With TRAIN=1 nothing is unpacked: the whole smoke pipeline (train, collect, discover, fit, sweep) runs
# on the GPU host into runs/$RUNS (GPU-trained policies: other rows than the CPU-trained ones).
# Otherwise only the sweep and report stages rerun (their keys include the eval size). Results are packed
# into $OUT/gpu-4096.tgz (experiments/results/smoke/$LABEL/ once unpacked at the project root); two
# subsets writing one label each pack the whole label folder when they end, so the later pack holds both.
set -u
cd "$(dirname "$0")/../.."
LIMIT=${1:-540}
R="${OUT:-runs/gpu-out}"; mkdir -p "$R" runs
export PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest MPLBACKEND=Agg
ENVS=${ENVS:-hopper walker2d humanoid}
LOG="$R/smoke_matrix_gpu-${ENVS// /-}.log"
nvidia-smi --query-gpu=name,memory.total --format=csv | tee "$LOG"
[ -d "runs/${RUNS:-smoke}" ] || [ -n "${TRAIN:-}" ] || tar xzf gpu_carry/smoke-runs.tgz -C runs || exit 1
t0=$SECONDS
timeout "$LIMIT" python3 experiments/smoke_matrix.py --runs "runs/${RUNS:-smoke}" --envs $ENVS --algos ${ALGOS:-ppo sac} --eval-envs 4096 --label "${LABEL:-gpu-4096}" ${SET:+--set $SET} 2>&1 \
  | grep --line-buffered -v "Failed to import" | tee -a "$LOG"
echo "matrix rc ${PIPESTATUS[0]} after $((SECONDS - t0)) s" | tee -a "$LOG"
tar czf "$R/.gpu-4096.tgz.$$" --exclude='.*' "experiments/results/smoke/${LABEL:-gpu-4096}" && mv -f "$R/.gpu-4096.tgz.$$" "$R/gpu-4096.tgz"
ls -la "$R"
