"""`c2net explain`: why a corrected policy acts as it does, from a finished pipeline run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from c2net_jax.cli.common import EpisodeOpt, EpisodeSeedOpt, ForceOpt, RunOpt


def _floats(text: str, size: int, what: str) -> list[float]:
  """`size` comma-separated finite numbers (`what`: the option, for the error)."""
  import math

  try:
    values = [float(x) for x in text.split(",")]
  except ValueError:
    raise ValueError(f"{what}: expected {size} comma-separated numbers, got {text!r}") from None
  if len(values) != size:
    raise ValueError(
      f"{what}: expected {size} numbers (one per action dimension), got {len(values)}"
    )
  if not all(math.isfinite(v) for v in values):
    raise ValueError(f"{what}: expected finite numbers, got {text!r}")
  return values


def _in_range(values: list[float], dims: list[int], what: str, spec) -> None:
  """ValueError unless each value lies in the env's action range [action_low, action_high]."""
  low, high = float(spec.action_low), float(spec.action_high)
  for v, d in zip(values, dims):
    if not low <= v <= high:
      raise ValueError(
        f"{what}: {v:g} for {spec.action_names[d]} is outside the action range [{low:g}, {high:g}]"
      )


def register(app: typer.Typer) -> None:
  @app.command("explain")
  def explain_command(
    run: RunOpt,
    episode: EpisodeOpt = 0,
    step: Annotated[int, typer.Option("--step", help="Step of that episode to explain.")] = 100,
    alternative: Annotated[
      Optional[str],
      typer.Option(
        "--alternative",
        help="Action b of 'why a and not b', comma-separated (default: the uncorrected action).",
      ),
    ] = None,
    intervene: Annotated[
      Optional[str],
      typer.Option(
        "--intervene",
        help="Counterfactual ACTION=VALUE (an action name or index): the learned models' next state "
        "and returns had that dimension taken VALUE.",
      ),
    ] = None,
    threshold: Annotated[
      float, typer.Option("--threshold", help="Edges kept above this normalised NCM edge weight.")
    ] = 0.1,
    unroll: Annotated[int, typer.Option("--unroll", help="Steps the causal paths span.")] = 2,
    seed: EpisodeSeedOpt = 0,
    out: Annotated[
      Optional[Path], typer.Option("--out", help="Output directory (default RUN/explain).")
    ] = None,
    force: ForceOpt = False,
  ) -> None:
    """The explanatory causal subgraph (PNG/SVG/DOT/JSON) and one decision explained: raw vs
    corrected action, each dimension's causal weights, why this action and not another, and a
    counterfactual."""
    from c2net_jax.cli.common import check_int, check_seed, setup_jax
    from c2net_jax.cli.outputs import check_output_dir

    check_seed("--seed", seed)
    check_int("--episode", episode, 0)
    check_int("--step", step, 0)
    check_int("--unroll", unroll)
    if not (run / "summary.json").is_file():
      raise ValueError(f"--run {run}: not a finished c2net pipeline run (no summary.json)")
    out = out or run / "explain"
    check_output_dir("--out", out, force, "explanation.json")
    setup_jax()
    import envs
    from c2net_jax.report import explain
    from c2net_jax import storage
    from c2net_jax.training.policy import load_policy

    ex, policy_dir = explain.load(run)
    if unroll > ex.spec.episode_length:
      raise ValueError(
        f"--unroll {unroll}: causal paths span at most an episode ({ex.spec.episode_length} steps)"
      )
    if step >= ex.spec.episode_length:
      raise ValueError(
        f"--step {step}: {ex.spec.name}'s episodes last {ex.spec.episode_length} steps; give a "
        f"step in [0, {ex.spec.episode_length - 1}]"
      )
    sub = explain.subgraph(ex.graph, ex.fitted.edge_weights, threshold)
    paths = explain.action_paths(ex.graph, ex.fitted.edge_weights, unroll, threshold)
    cf_dim, cf_value = None, None
    if intervene is not None:
      name, sep, value = intervene.partition("=")
      names = list(ex.spec.action_names)
      if not sep or not (name in names or name.isdigit()):
        raise ValueError(f"--intervene: expected ACTION=VALUE with ACTION one of {names}")
      cf_dim = names.index(name) if name in names else int(name)
      if cf_dim >= len(names):
        raise ValueError(f"--intervene: action index {cf_dim} is not below {len(names)}")
      cf_value = _floats(value, 1, "--intervene")[0]
      _in_range([cf_value], [cf_dim], "--intervene", ex.spec)
    b = None
    if alternative is not None:
      b = _floats(alternative, ex.spec.action_size, "--alternative")
      _in_range(b, list(range(ex.spec.action_size)), "--alternative", ex.spec)
    env = envs.make(ex.spec.name)
    policy_fn, params, _ = load_policy(policy_dir, expect_spec=env.spec)
    obs = explain.state_at(env, policy_fn, params, seed, episode, step)
    import jax
    import numpy as np

    raw = np.asarray(policy_fn(params, obs, jax.random.PRNGKey(0)))
    dec = explain.decision(ex, obs, raw)
    a = np.asarray(dec["corrected_action"], np.float32)
    con = explain.contrast(ex, obs, a, raw if b is None else np.asarray(b, np.float32), paths)
    cf = None if cf_dim is None else explain.counterfactual(ex, obs, raw, cf_dim, cf_value)
    result = {
      "run": str(run),
      "episode": episode,
      "step": step,
      "seed": seed,
      "observation": dict(zip(ex.spec.state_names, obs.tolist())),
      "decision": dec,
      "contrast": con,
      "counterfactual": cf,
      "paths": paths[:50],
    }
    storage.write_json(out / "explanation.json", result)
    storage.write_json(out / "subgraph.json", sub)
    storage.write_text(out / "subgraph.dot", explain.to_dot(sub))
    explain.draw_paths(paths, out / "causal_paths")
    body = explain.text(dec, con, cf)
    storage.write_text(
      out / "explanation.md",
      f"# Why {ex.spec.name}'s corrected policy acts as it does (episode {episode}, step {step})\n\n"
      + body,
    )
    print(body, end="")
    print(f"-> {out} (explanation.md/json, subgraph.json/dot, causal_paths.png/svg)")
