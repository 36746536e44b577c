"""A known-answer test of the correction on causal_chain: policies of known sub-optimality, the oracle's
weights and the pipeline's, under each weighting (effect, aligned, gain).

causal_chain's actions are helpful (raising them raises `progress`), harmful (raising them lowers
`drift`) or idle, so the optimal constant action is +1 / -1 / 0 by role. Three policies, each a
constant mean action plus Gaussian noise of std `POLICY_NOISE` per step and dimension, clipped to
the action range (a stochastic policy; every arm of a sweep draws the same noise):
  optimal       that action (the best mean; its noise, clipped at the range's edge, loses a little)
  timid         0.3 x optimal (the right directions, too small: amplifying the active dims helps)
  wrong-signed  -0.5 x optimal (every active dim driven the wrong way: only damping them helps)
The noise is what makes the paired episodes differ: the chain is linear, so with a constant action
the corrected-minus-uncorrected return would be the same in every episode (the reset and transition
noise add to both arms alike) and the 64 episodes would be one.
Weight sources: two oracles from the env's own equations, the immediate action influence
(`true_action_influence`, d r_t / d a_t) and the return influence (d G_t / d a_t, G discounted with
gamma 0.99 over 200 steps of the noise-free dynamics from s = 0, later actions 0; what the NCM
estimates), and the pipeline's (transitions of a uniform random policy -> Fisher-z discovery ->
GNN-NCM fit). Every (policy, weighting, source) is swept over the same lambda x
tau grid, chosen on validation seeds and reported on held-out seeds (64 paired episodes of 200 steps).
The table says which weighting recovers the return oracle's correction (the same choice, a setting or
lambda = 0, and when a setting is chosen a held-out change of the same sign), and whether the
pipeline's gain beats every placebo control (`c2net_jax.evaluate.controls`: permuted, negated and random W).

    python experiments/known_answer.py [--out experiments/results/known_answer]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax
import jax.numpy as jnp
import numpy as np

import envs
from c2net_jax.evaluate import controls
from c2net_jax import storage
from c2net_jax.collect import CollectConfig, collect_transitions, random_policy
from c2net_jax.evaluate.correct import WEIGHTINGS
from c2net_jax.discover import DiscoverConfig, discover_graph
from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout
from c2net_jax.evaluate.sweep import SweepConfig, sweep_and_select
from c2net_jax.ncm import NCMConfig, fit_ncm
from c2net_jax.report.markdown import table

GAMMA = 0.99  # the Monte Carlo returns the NCM is fitted on (CollectConfig's default)
SWEEP = SweepConfig(lams=(0.25, 0.5, 1.0), taus=(0.5, 1.0, 2.0))
EVAL = dict(num_envs=64, num_steps=200, policy_mode="stochastic")
POLICY_NOISE = 0.1  # std of each policy's Gaussian noise around its constant mean action


def noisy_constant_policy(params, obs, key):
  """The action `params` plus N(0, POLICY_NOISE^2) noise, clipped to [-1, 1], whatever the state."""
  return jnp.clip(params + POLICY_NOISE * jax.random.normal(key, params.shape), -1.0, 1.0)


noisy_constant_policy.policy_mode = "stochastic"


def policies(env) -> dict[str, np.ndarray]:
  roles = np.asarray(env.action_roles)
  optimal = np.where(roles == "help", 1.0, np.where(roles == "harm", -1.0, 0.0)).astype(np.float32)
  return {"optimal": optimal, "timid": 0.3 * optimal, "wrong-signed": -0.5 * optimal}


def return_influence(env, gamma: float = GAMMA, horizon: int = 200) -> np.ndarray:
  """d G / d a_0 [action, reward] from s = 0 under the noise-free dynamics (exact: the chain is linear)."""
  n = env.config.n_state

  def discounted(a0):
    def step(carry, t):
      s, total = carry
      out = env.mean_outputs(s, jnp.where(t == 0, 1.0, 0.0) * a0)
      return (out[:n], total + gamma**t * out[n:]), None

    (_, total), _ = jax.lax.scan(step, (jnp.zeros(n), jnp.zeros(2)), jnp.arange(horizon))
    return total

  return np.asarray(jax.jacfwd(discounted)(jnp.zeros(env.action_size)).T, np.float32)


def pipeline_weights(env, seed: int = 0) -> tuple[np.ndarray, int]:
  data = collect_transitions(
    env,
    random_policy(env.action_size),
    CollectConfig(num_transitions=20_000, num_envs=64, seed=seed),
  )
  graph = discover_graph(data, DiscoverConfig())
  fitted = fit_ncm(data, graph, NCMConfig(hidden=64, epochs=20, seed=seed))
  return np.asarray(fitted.precomputed_weights), graph.num_edges


def run(out: Path) -> dict:
  env = envs.make("causal_chain")
  spec = env.spec
  learned, edges = pipeline_weights(env)
  sources = {
    "oracle_immediate": np.asarray(env.true_action_influence(), np.float32),
    "oracle_return": return_influence(env),
    "pipeline": learned,
  }
  rows = []
  for weighting in WEIGHTINGS:
    rollout = make_paired_rollout(
      env, noisy_constant_policy, spec, EvalConfig(**EVAL, weighting=weighting)
    )
    for name, action in policies(env).items():
      row = {"policy": name, "weighting": weighting}
      for source, W in sources.items():
        r = sweep_and_select(rollout, spec, jnp.asarray(action), W, None, SWEEP)
        h = r["heldout"]["return"]
        row[source] = {
          "chosen": r["chosen"],
          "heldout_arm": r["heldout_arm"],
          "baseline_mean": h["baseline_mean"],
          "treated_mean": h["treated_mean"],
          "pct_change": h["pct_change"],
          "diff_ci": h["diff_ci"],
          "paired_p": h["paired_p"],
          "mean_gain": r["heldout"]["actions"]["mean_gain"],
        }
      row["recovers_oracle"] = recovers(row["oracle_return"], row["pipeline"])
      W = sources["pipeline"]
      ctl = controls.sweep_with_controls(
        rollout, spec, jnp.asarray(action), W, SWEEP, controls.control_weights(W)
      )
      row["controls"] = ctl["verdict"]
      rows.append(row)
  result = {
    "env": "causal_chain",
    "eval": EVAL,
    "policy_noise": POLICY_NOISE,
    "sweep": SWEEP,
    "pipeline_graph_edges": edges,
    "weights": {k: v.tolist() for k, v in sources.items()},
    "action_names": list(spec.action_names),
    "reward_names": list(spec.reward_names),
    "rows": rows,
    "packages": storage.package_versions(),
  }
  storage.write_json(out / "results.json", result)
  storage.write_text(out / "table.md", markdown(result))
  return result


def recovers(oracle: dict, other: dict) -> bool:
  """The same choice (a setting or lambda = 0) and, when a setting is chosen, a change of the same sign."""
  helps = oracle["chosen"]["correction_helps_on_validation"]
  if helps != other["chosen"]["correction_helps_on_validation"]:
    return False
  return (not helps) or bool(np.sign(oracle["pct_change"]) == np.sign(other["pct_change"]))


def _cell(r: dict) -> str:
  chosen = r["chosen"]
  arm = r["heldout_arm"]
  setting = (
    f"({chosen['lam']:g}, {chosen['tau']:g})"
    if chosen["correction_helps_on_validation"]
    else f"lambda = 0 (best arm ({arm['lam']:g}, {arm['tau']:g}))"
  )
  lo, hi = r["diff_ci"]
  return (
    f"{setting}: {r['baseline_mean']:.1f} -> {r['treated_mean']:.1f} ({r['pct_change']:+.1f} %, "
    f"[{lo:.2f}, {hi:.2f}])"
  )


def markdown(result: dict) -> str:
  lines = [
    "# Known-answer test of the correction (causal_chain)",
    "",
    "Policies of known sub-optimality (constant mean actions), corrected with two oracles' weights (the env's true "
    "immediate action influence d r / d a, and its return influence d G / d a, gamma 0.99, which is what "
    "the NCM estimates) and with the pipeline's (random-policy data -> Fisher-z discovery, "
    f"{result['pipeline_graph_edges']} edges -> GNN-NCM), under each weighting; lambda x tau chosen on "
    "validation seeds, held-out seeds reported (64 paired episodes of 200 steps; each policy is its "
    f"constant mean action plus Gaussian noise of std {result['policy_noise']:g}, clipped, the same "
    "draws in every arm, so the episodes differ; in brackets the 95 % CI of the held-out difference). "
    "`recovers` = the "
    "pipeline's weights make the return oracle's choice (a setting or lambda = 0) and, when a setting is "
    "chosen, a held-out change of the same sign. Reproduce with `python experiments/known_answer.py`.",
    "",
    *table(
      "policy | weighting | immediate oracle | return oracle | pipeline | recovers | beats every control",
      [
        (
          r["policy"],
          r["weighting"],
          _cell(r["oracle_immediate"]),
          _cell(r["oracle_return"]),
          _cell(r["pipeline"]),
          "yes" if r["recovers_oracle"] else "no",
          "yes" if r["controls"]["attributable"] else "no",
        )
        for r in result["rows"]
      ],
    ),
  ]
  lines += ["", "Controls (pipeline weights):", ""]
  lines += [
    f"- {r['policy']}, {r['weighting']}: {r['controls']['sentence']}" for r in result["rows"]
  ]
  names = result["action_names"]
  lines += ["", "Weights W [action, reward] (" + ", ".join(result["reward_names"]) + "):", ""]
  for source, W in result["weights"].items():
    rows = "; ".join(f"{a} {', '.join(f'{x:+.3f}' for x in w)}" for a, w in zip(names, W))
    lines.append(f"- {source}: {rows}")
  return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "known_answer")
  args = parser.parse_args(argv)
  run(args.out)
  print((args.out / "table.md").read_text())
  return 0


if __name__ == "__main__":
  sys.exit(main())
