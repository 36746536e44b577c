#!/usr/bin/env bash
# `c2net train --preset paper` (or PRESET=sb3 ...) runs on the GPU host, resumable across time-limited GPU jobs.
#   experiments/gpu/train_paper.sh LIMIT_S ENV/ALGO [ENV/ALGO ...]
#   e.g. experiments/gpu/train_paper.sh 540 humanoid/ppo azureloong_forward/ppo
#        PRESET=sb3 NUM_EVALS=21 experiments/gpu/train_paper.sh 1500 hopper/sac walker2d/sac
#        PRESET=sb3 SEED=1 experiments/gpu/train_paper.sh 1500 hopper/sac   (runs/train-hopper-sac-sb3-s1)
#        PRESET=sb3 OVERRIDES="num_timesteps=1000000" experiments/gpu/train_paper.sh 1500 humanoid/sac
#   (OVERRIDES: `c2net train` key=value options for a fresh run, recorded in its config.json;
#    RUNS: where run directories live, default runs/; CARRY: where unfinished runs are looked for,
#    default gpu_carry/)
# Runs them one after another within LIMIT_S seconds in all. A run left unfinished by an earlier
# job, copied to gpu_carry/<run name>.tgz, continues from its latest checkpoint
# (`c2net train --resume`, the same final params as an uninterrupted run). Every run directory is
# packed into $OUT/<run name>.tgz afterwards, with only the newest checkpoint's loop state
# (a SAC loop state holds the replay buffer: 1M transitions are 110 MB to 2 GB, too large to copy
# around, so paper SAC runs must finish within one job). A finished run is packed with only its
# snapshot and final checkpoints (`run.json` still lists every step that was saved).
set -u
cd "$(dirname "$0")/../.."
LIMIT=${1:?limit seconds}; shift
PRESET=${PRESET:-paper}; NUM_EVALS=${NUM_EVALS:-11}; SEED=${SEED:-0}
# Seed 0 keeps the plain run name; other training seeds add -sSEED.
SUFFIX=""; [ "$SEED" = 0 ] || SUFFIX="-s$SEED"
run_name() { echo "train-${1%/*}-${1#*/}-$PRESET$SUFFIX"; }  # ENV/ALGO -> its run directory name
R="${OUT:-runs/gpu-out}"; RUNS=${RUNS:-runs}; CARRY=${CARRY:-gpu_carry}; mkdir -p "$R" "$RUNS"
export PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest MPLBACKEND=Agg
LOG="$R/train_paper.log"
nvidia-smi --query-gpu=name,memory.total --format=csv | tee -a "$LOG"
for job in "$@"; do
  ENV_NAME=${job%/*}; ALGO=${job#*/}; NAME=$(run_name "$job")
  LEFT=$((LIMIT - SECONDS))
  [ "$LEFT" -gt 60 ] || { echo "$NAME: no time left" | tee -a "$LOG"; continue; }
  if [ -f "$CARRY/$NAME.tgz" ]; then
    tar xzf "$CARRY/$NAME.tgz" -C "$RUNS" && echo "$NAME: resumed from $CARRY/$NAME.tgz" | tee -a "$LOG"
  fi
  if [ -f "$RUNS/$NAME/run.json" ]; then
    echo "$NAME: already finished" | tee -a "$LOG"
  elif [ -d "$RUNS/$NAME/checkpoints" ]; then
    timeout "$LEFT" python3 -m c2net_jax.cli train --resume "$RUNS/$NAME" 2>&1 | grep --line-buffered -v "Failed to import" | tee -a "$LOG"
  else
    timeout "$LEFT" python3 -m c2net_jax.cli train --env "$ENV_NAME" --algo "$ALGO" --preset "$PRESET" --num-evals "$NUM_EVALS" --seed "$SEED" --out "$RUNS/$NAME" ${OVERRIDES:-} 2>&1 \
      | grep --line-buffered -v "Failed to import" | tee -a "$LOG"
  fi
  echo "$NAME: rc ${PIPESTATUS[0]} at $SECONDS s" | tee -a "$LOG"
  # Only the newest loop state is packed (enough to resume); older checkpoints keep their params.
  # A finished run keeps only its snapshot and final checkpoints, params only (archives are kept
  # under 16 MiB each: ten humanoid PPO checkpoints and a loop state are ~18 MB).
  OLD=$(ls -d "$RUNS/$NAME"/checkpoints/0* 2>/dev/null | sort | head -n -1)
  for d in $OLD; do rm -f "$d/loop_state.npz"; done
  [ -f "$RUNS/$NAME/run.json" ] && python3 - "$RUNS/$NAME" <<'PY'
import json, shutil, sys
from pathlib import Path
run = Path(sys.argv[1]); info = json.loads((run / "run.json").read_text())
keep = {int(s) for s in info["snapshots"].values()} | {int(info["final_step"])}
for d in (run / "checkpoints").iterdir():
  if d.name.isdigit() and int(d.name) not in keep:
    shutil.rmtree(d)
  elif d.name.isdigit():
    (d / "loop_state.npz").unlink(missing_ok=True)
PY
  [ -d "$RUNS/$NAME" ] && tar czf "$R/$NAME.tgz" -C "$RUNS" "$NAME"
done
# The table rows of the finished runs (experiments/results/train/ once merged on the CPU host).
DONE=$(for job in "$@"; do d="$RUNS/$(run_name "$job")"; [ -f "$d/run.json" ] && echo "$d"; done)
[ -n "$DONE" ] && python3 experiments/train_table.py $DONE --out "$R/train" 2>&1 | grep --line-buffered -v "Failed to import" | tail -n 12
ls -la "$R"
