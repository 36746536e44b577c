"""Test data shared by several test modules: command lines and budgets of causal_chain runs."""

from __future__ import annotations

# The stages a pipeline run without a state-weight head finishes, in order.
PIPELINE_STAGES = ["train", "collect", "discover", "fit", "sweep", "report"]

# CPU-test budgets of a causal_chain pipeline run: small training, short fit, a 2 x 2 grid.
SMALL_PIPELINE = {
  "train_overrides": {"num_timesteps": 20_000},
  "collect.num_transitions": 4096,
  "ncm.epochs": 3,
  "ncm.hidden": 16,
  "eval.num_envs": 16,
  "eval.num_steps": 100,
  "sweep.lams": (0.5, 1.0),
  "sweep.taus": (0.5, 2.0),
}

# A policy and an NCM that do not exist: `evaluate` and `sweep` given them fail on their other
# options, before loading anything.
NO_SUCH_MODELS = ["--policy", "no/such/run", "--ncm", "no/such/ncm"]


def collect_random(*extra: str, env: str = "causal_chain") -> list[str]:
  """The argv of `c2net collect` under the uniform random policy on `env`, then `extra`."""
  return ["collect", "--policy", "random", "--env", env, *extra]
