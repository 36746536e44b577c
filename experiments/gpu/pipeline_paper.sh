#!/usr/bin/env bash
# `c2net pipeline --env ENV --preset paper` on the GPU host, resumable across time-limited GPU jobs.
#   experiments/gpu/pipeline_paper.sh ENV [ALGO] [LIMIT_S]
# A run left by an earlier job, copied to gpu_carry/pipeline-ENV-ALGO-paper.tgz,
# it is unpacked first, so the pipeline skips its finished stages. The pipeline gets LIMIT_S seconds
# (default 540), then the run directory is packed into $OUT (transitions left out once the NCM is fitted) for the next job.
set -u
cd "$(dirname "$0")/../.."
ENV_NAME=${1:?env}; ALGO=${2:-ppo}; LIMIT=${3:-540}
R="${OUT:-runs/gpu-out}"; mkdir -p "$R" runs
NAME="pipeline-$ENV_NAME-$ALGO-paper"
export PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest MPLBACKEND=Agg
nvidia-smi --query-gpu=name,memory.total --format=csv | tee "$R/$NAME.log"
[ -f "gpu_carry/$NAME.tgz" ] && tar xzf "gpu_carry/$NAME.tgz" -C runs && echo "resumed from gpu_carry/$NAME.tgz" | tee -a "$R/$NAME.log"
t0=$SECONDS
timeout "$LIMIT" python3 -m c2net_jax.cli pipeline --env "$ENV_NAME" --algo "$ALGO" --preset paper --out "runs/$NAME" 2>&1 \
  | grep --line-buffered -v "Failed to import" | tee -a "$R/$NAME.log"
echo "pipeline rc ${PIPESTATUS[0]} after $((SECONDS - t0)) s" | tee -a "$R/$NAME.log"
EXCL=(); ls runs/"$NAME"/stages/fit-*/done.json > /dev/null 2>&1 && EXCL=(--exclude transitions.npz)  # needed until fitted
tar czf "$R/$NAME.tgz" -C runs "${EXCL[@]}" "$NAME"
ls -la "$R"
