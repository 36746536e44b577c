#!/usr/bin/env bash
# Lands what GPU queue runs brought back and retabulates the `paper` seed rows from them:
#   experiments/gpu/land.sh [OUT_DIR ...]     (from the repository root; OUT_DIRs in run order)
# Restores the full checkout (after `git sparse-checkout set ... < experiments/gpu/sparse-checkout`),
# lands each OUT_DIR (`c2net queue land`), then, for hopper, walker2d and humanoid PPO `paper`, the
# deterministic and the stochastic policy, tabulates every seed whose pipeline has landed in
# experiments/results/seeds-paper-runs/ (`experiments/seed_replication.py --tabulate-only`, seed 0
# correcting <env>-ppo-paper, seed S <env>-ppo-paper-sS) and stages the results for a commit.
set -euo pipefail
cd "$(dirname "$0")/../.."
# Run with the project's environment active (its python3 has the package's dependencies).
if ! python3 -c "import c2net_jax" >/dev/null 2>&1; then
  echo "land.sh: $(command -v python3) cannot import c2net_jax; activate the project's environment" >&2
  exit 2
fi
git sparse-checkout disable
for out in "$@"; do
  python3 -m c2net_jax.cli queue land "$out"
done
# --tabulate-only tabulates the seeds whose pipelines have landed and skips the others.
for mode in deterministic stochastic; do
  for env in hopper walker2d humanoid; do
    base=experiments/results/baselines/$env-ppo-paper
    python3 experiments/seed_replication.py --envs "$env" --algos ppo --preset paper \
      --seeds 0 1 2 3 4 5 6 7 8 9 --policy "$base" "$base"-s{1..9} --eval-envs 256 \
      --runs experiments/results/seeds-paper-runs --policy-mode "$mode" --tabulate-only
  done
done
git add -A experiments/gpu/state experiments/results benchmarks/results
git status --short
