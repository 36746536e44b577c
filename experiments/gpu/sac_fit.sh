#!/usr/bin/env bash
# `sb3` SAC (or PRESET=...) on one env within LIMIT_S seconds: as many of the preset's env steps as fit.
#   experiments/gpu/sac_fit.sh LIMIT_S ENV [SEED]    e.g. experiments/gpu/sac_fit.sh 1500 humanoid
#   experiments/gpu/sac_fit.sh 0 ENV                  only the two rates (the `sac_graphs` benchmark step)
# SAC makes one gradient update per env step, one after another, so its rate is set by kernel-launch
# latency, not by the card's size. This first times one training epoch without and with XLA's command
# buffers over loops and conditionals ($OUT/rate_plain.json, $OUT/rate_graphs.json), keeps the faster,
# then trains with `experiments/gpu/train_paper.sh` for the preset's budget or, when that does not
# fit the time left at the measured rate, for the steps that do (rounded down to 100k; none: nothing
# is trained), given as `num_timesteps=N` (recorded in the run's config.json; its table row says so).
# The choice is printed and written to $OUT/sac_fit.json. Set OUT; the run is packed as train_paper.sh does.
set -u
cd "$(dirname "$0")/../.."
LIMIT=${1:?limit seconds}; ENV_NAME=${2:?env}; SEED=${3:-0}; PRESET=${PRESET:-sb3}
R="${OUT:-runs/gpu-out}"; mkdir -p "$R"
export PYTHONUNBUFFERED=1 JAX_DEFAULT_MATMUL_PRECISION=highest MPLBACKEND=Agg
GRAPHS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL"
rate() {  # rate OUT_JSON [XLA_FLAGS]
  XLA_FLAGS="${2:-}" timeout 240 python3 benchmarks/train_throughput.py --envs "$ENV_NAME" --algos sac --preset "$PRESET" \
    --sac-epoch-steps 2000 --epochs 2 --out "$1" 2>&1 | grep -v "Failed to import" | tail -n 2
}
rm -f "$R/rate_plain.json" "$R/rate_graphs.json"
rate "$R/rate_plain.json"
rate "$R/rate_graphs.json" "$GRAPHS"
[ "$LIMIT" -gt 0 ] || exit 0
LEFT=$((LIMIT - SECONDS))
CHOICE=$(python3 - "$R" "$ENV_NAME" "$LEFT" "$GRAPHS" "$PRESET" <<'PY'
import json, sys
from pathlib import Path
sys.path.insert(0, ".")
out, env, left, graphs, preset = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
rates = {}
for name, flags in (("plain", ""), ("graphs", graphs)):
  f = out / f"rate_{name}.json"
  rows = json.loads(f.read_text())["rows"] if f.is_file() else []
  if rows and "env_steps_per_s" in rows[0]:
    rates[name] = (rows[0]["env_steps_per_s"], flags)
if not rates:
  sys.exit("sac_fit.sh: neither rate could be measured")
best = max(rates, key=lambda k: rates[k][0])
sps, flags = rates[best]
from c2net_jax.training.train import TrainConfig
budget = TrainConfig(env=env, algo="sac", preset=preset).brax_kwargs()["num_timesteps"]
# Evaluations, compile, the final evaluation and packing: a fifth of the time left, at least 4 minutes.
train_s = left - max(240, left // 5)
fits = int(sps * train_s)
steps = budget if fits >= budget else fits // 100_000 * 100_000
choice = {"rates": {k: v[0] for k, v in rates.items()}, "chosen": best, "xla_flags": flags,
          "preset_num_timesteps": budget, "num_timesteps": steps, "seconds_left": left}
(out / "sac_fit.json").write_text(json.dumps(choice, indent=2))
print(f"{best}|{flags}|{steps}|{budget}")
PY
) || { echo "sac_fit.sh: no rate measured; nothing trained" >&2; exit 1; }
CHOICE=${CHOICE##*$'\n'}  # its last line (anything an import printed comes before it)
IFS='|' read -r BEST FLAGS STEPS BUDGET <<< "$CHOICE"
echo "sac_fit: $BEST ($FLAGS) -> $STEPS of the preset's $BUDGET env steps in the $((LIMIT - SECONDS)) s left"
[ "$STEPS" -gt 0 ] || { echo "sac_fit.sh: under 100k env steps fit in the time left; nothing trained" >&2; exit 1; }
OVR=""; [ "$STEPS" -lt "$BUDGET" ] && OVR="num_timesteps=$STEPS"
XLA_FLAGS="$FLAGS" OVERRIDES="$OVR" PRESET="$PRESET" NUM_EVALS=11 SEED="$SEED" \
  bash experiments/gpu/train_paper.sh $((LIMIT - SECONDS)) "$ENV_NAME/sac"
