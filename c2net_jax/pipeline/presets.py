"""The pipeline's budgets: `smoke` (CPU minutes), `sb3` (trained baselines corrected on a CPU) and
`paper` (GPU). A preset is a nested dict of `PipelineConfig` overrides for an env."""

from __future__ import annotations

from typing import Any

PRESETS = ("smoke", "sb3", "paper")

LOCOMOTION = ("hopper", "walker2d", "humanoid")

# The CPU-sized settings the `smoke` and `sb3` presets start from.
_CPU_BASE: dict[str, Any] = {
  "collect": {"num_transitions": 20_000, "num_envs": 64},
  "ncm": {"epochs": 20, "hidden": 64},
  "ncm_seeds": 1,
  "eval": {"num_envs": 64, "num_steps": None},
}

# A 3 x 2 grid: 7 arms with lambda = 0.
_GRID_3X2 = {"lams": (0.25, 0.5, 1.0), "taus": (0.5, 2.0)}


def _large_graph(env: str) -> bool:
  """Graphs of hundreds of nodes and thousands of edges: fitted at hidden 32 on a CPU, 64 on a GPU."""
  return env == "humanoid" or env.startswith("azureloong")


def preset(name: str, env: str) -> dict[str, Any]:
  """The overrides preset `name` applies for `env` (ValueError for an unknown preset)."""
  if name == "paper":
    # GPU budget: 4096 envs per arm over full episodes; a 3 x 3 grid (10 arms with lambda = 0).
    # Large graphs at hidden 64: the GNN's readout reads every node's embedding (nodes x hidden x
    # hidden weights), 16 MiB per member at 128 for humanoid's 247 nodes, so four members at 128
    # (65 MiB) are more than a fitted run can carry between two short GPU runs.
    return {
      "collect": {"num_transitions": 20_000, "num_envs": 1024},
      "ncm": {"epochs": 50, "hidden": 64 if _large_graph(env) else 128},
      "ncm_seeds": 4,
      "eval": {"num_envs": 4096},
      "sweep": {"lams": (0.25, 0.5, 1.0), "taus": (0.5, 1.0, 2.0)},
      # 127 arms with controls, over 1B env steps for humanoid: groups of 16 arms (about a minute
      # each on an H100) that a time-limited run keeps as they finish.
      "arm_chunk": 16,
    }
  if name == "smoke":
    out = merge(_CPU_BASE, {})
    if env in LOCOMOTION or env.startswith(("azureloong", "playground:")):
      # The paper's 500-step window.
      out = merge(out, {"eval": {"num_steps": 500}, "sweep": _GRID_3X2})
    if _large_graph(env):
      out = merge(out, {"ncm": {"hidden": 32}})
    return out
  if name == "sb3":
    # Full episodes and 128 paired episodes per arm.
    out = merge(_CPU_BASE, {"eval": {"num_envs": 128}, "sweep": _GRID_3X2})
    if env == "humanoid":
      out = merge(out, {"ncm": {"hidden": 32}})
    return out
  raise ValueError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")


def merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
  """`base` updated by `overrides`, dicts merged key by key (one level of nesting)."""
  out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
  for k, v in overrides.items():
    if isinstance(v, dict) and isinstance(out.get(k), dict):
      out[k] = {**out[k], **v}
    else:
      out[k] = dict(v) if isinstance(v, dict) else v
  return out
