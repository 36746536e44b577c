"""Checks the discovered action -> next-state edges against MJX's own physics (its Jacobian).

Discovery sees only samples; the simulator knows the answer locally: d s_t+1 / d a_t, which MJX
gives by differentiating `env.step` (forward mode, one JVP per action). For states visited by the
random policy (the one the committed graphs were discovered from), each (action j, next-state i) pair
gets a standardised local effect

    effect[j, i] = mean over states of |d s_t+1,i / d a_j| * std(a_j) / std(s_t+1,i - s_t,i)

(how many standard deviations of the one-step change one standard deviation of the action causes,
to first order; the change, not the level, because discovery conditions on s_t, so its score
measures what a_t explains of s_t+1 beyond s_t). The script compares it with the discovered graph: for every next-state output, whether the
discovered strongest action parent is the Jacobian's strongest action, the Spearman rank correlation
of discovered scores with effects over all action -> next-state pairs, and the precision / recall of
the discovered action -> next-state edges against "effect > --effect-threshold". It also lists the
discovered edges between the two legs (walker2d), the edges a reader is most likely to doubt.

    python experiments/check_graph_mjx.py --envs hopper walker2d [--states 1024]

Writes experiments/results/graphs/<env>/mjx_check.{json,md}. Reads graph.json (fisherz) there.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from c2net_jax.discover import edge_metrics  # noqa: E402
from c2net_jax.report.markdown import table  # noqa: E402

RESULTS = ROOT / "experiments" / "results" / "graphs"


def local_effects(env, num_states: int, steps: int, seed: int) -> tuple[np.ndarray, dict]:
  """effect [action, obs] (see module docstring) over healthy states of random-policy rollouts."""
  import jax
  import jax.numpy as jnp

  A = env.action_size
  n_envs = max(1, num_states // steps)

  def rollout(key):
    k_reset, k_act = jax.random.split(key)
    state0 = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))

    def body(state, k):
      a = jax.random.uniform(k, (n_envs, A), minval=-1.0, maxval=1.0)
      return jax.vmap(env.step)(state, a), (state, a)

    _, (states, actions) = jax.lax.scan(body, state0, jax.random.split(k_act, steps))
    return states, actions

  def jac_and_next(state, action):
    def f(a):  # the next obs, with `done` as an auxiliary output (one env.step, not two)
      nxt = env.step(state, a)
      return nxt.obs, nxt.done

    nxt, jvps, done = jax.vmap(
      lambda v: jax.jvp(f, (action,), (v,), has_aux=True), out_axes=(None, 0, None)
    )(jnp.eye(A))
    return jvps, nxt, done  # jvps [A, obs]

  t0 = time.perf_counter()
  states, actions = jax.jit(rollout)(jax.random.PRNGKey(seed))
  # [steps, envs, ...] -> [steps * envs, ...]; explicit sizes, since MJX's state has empty leaves
  flat = jax.tree.map(
    lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), (states, actions)
  )
  healthy = np.asarray(flat[0].done) < 0.5
  if jax.default_backend() == "cpu":
    # One state at a time: vmapped over states, MJX's constraint solve becomes a batched triangular
    # solve, whose parallel CPU kernel deadlocked on walker2d (jaxlib 0.10, 2 cores: every thread
    # waiting in TriMatrixEquationSolverKernel / ParallelBatchMap). Unbatched, the action tangents
    # only add right-hand sides to one solve. (The cause, XLA's CPU schedule running one batched
    # LAPACK call per pool worker, is now avoided on import, envs/_xla_cpu.py; this path was kept.)
    J, nxt, done = jax.jit(lambda s, a: jax.lax.map(lambda sa: jac_and_next(*sa), (s, a)))(*flat)
  else:
    J, nxt, done = jax.jit(jax.vmap(jac_and_next))(*flat)
  J, nxt, obs = np.asarray(J), np.asarray(nxt), np.asarray(flat[0].obs)
  keep = healthy & (np.asarray(done) < 0.5) & np.all(np.isfinite(J), axis=(1, 2))
  J, delta = J[keep], (nxt - obs)[keep]
  a_std = 1.0 / np.sqrt(3.0)  # uniform on [-1, 1]
  s_std = delta.std(0)
  effect = np.abs(J).mean(0) * a_std / np.where(s_std > 1e-8, s_std, np.inf)
  return effect, {
    "states_used": int(keep.sum()),
    "states_sampled": int(len(keep)),
    "seconds": time.perf_counter() - t0,
  }


def compare(graph, effect: np.ndarray, spec, threshold: float) -> dict:
  """Discovered action -> next-state edges vs the Jacobian effects."""
  actions = list(spec.action_names)
  rows, pairs_score, pairs_effect, pairs_kept, pairs_true = [], [], [], [], []
  for i, s in enumerate(spec.state_names):
    out = f"next_{s}"
    if out not in graph.output_names:
      continue
    o = graph.output_names.index(out)
    scores = np.asarray(
      [
        graph.score[graph.input_names.index(a), o] if a in graph.input_names else 0.0
        for a in actions
      ]
    )
    kept = np.asarray(
      [
        bool(graph.adjacency[graph.input_names.index(a), o]) if a in graph.input_names else False
        for a in actions
      ]
    )
    eff = effect[:, i]
    true = eff > threshold
    pairs_kept += list(kept)
    pairs_true += list(true)
    pairs_score += list(np.where(kept, scores, 0.0))
    pairs_effect += list(eff)
    if true.any() or kept.any():
      rows.append(
        {
          "output": out,
          "jacobian_top": actions[int(eff.argmax())],
          "jacobian_top_effect": float(eff.max()),
          "discovered_top": actions[int(np.where(kept, scores, -1).argmax())]
          if kept.any()
          else None,
          "discovered": {a: round(float(scores[k]), 3) for k, a in enumerate(actions) if kept[k]},
          "effects": {a: round(float(eff[k]), 3) for k, a in enumerate(actions)},
        }
      )
  agree = [
    r
    for r in rows
    if r["discovered_top"] is not None and r["effects"][r["jacobian_top"]] > threshold
  ]
  m = edge_metrics(np.asarray(pairs_kept, bool), np.asarray(pairs_true, bool))
  return {
    "rows": rows,
    "precision": m["precision"],
    "recall": m["recall"],
    "true_positive": m["true_positives"],
    "false_positive": m["false_positives"],
    "false_negative": m["false_negatives"],
    "top_parent_agreement": sum(r["discovered_top"] == r["jacobian_top"] for r in agree)
    / max(len(agree), 1),
    "top_parent_outputs": len(agree),
    "spearman_score_vs_effect": float(spearmanr(pairs_score, pairs_effect).statistic),
  }


def cross_leg(result: dict) -> list[dict]:
  """Discovered edges from a right-leg actuator to a left-leg output or back (walker2d naming)."""
  out = []
  for r in result["rows"]:
    if not any(part in r["output"] for part in ("thigh", "leg_", "foot")):
      continue  # torso outputs belong to neither leg
    left_out = "_left_" in r["output"]
    for a, score in r["discovered"].items():
      if ("_left_" in a) != left_out:
        out.append({"action": a, "output": r["output"], "score": score, "effect": r["effects"][a]})
  return out


def markdown(env_name: str, res: dict, info: dict, threshold: float) -> str:
  lines = [
    f"# {env_name}: discovered action -> next-state edges vs MJX's Jacobian",
    "",
    f"{info['states_used']} healthy random-policy states (of {info['states_sampled']}); effect = mean |ds'/da| "
    f"x std(a) / std(s' - s); an edge is 'true' when effect > {threshold}. Made by "
    "`experiments/check_graph_mjx.py`.",
    "",
    f"- precision {res['precision']:.2f}, recall {res['recall']:.2f} (TP {res['true_positive']}, "
    f"FP {res['false_positive']}, FN {res['false_negative']})",
    f"- discovered strongest action parent = Jacobian's strongest action: {res['top_parent_agreement']:.0%} "
    f"of {res['top_parent_outputs']} outputs",
    f"- Spearman(discovered score, effect) over all action -> next-state pairs: "
    f"{res['spearman_score_vs_effect']:.2f}",
    "",
  ]
  cells = []
  for r in res["rows"]:
    disc = (
      ", ".join(
        f"{a} ({s:.2f}; effect {r['effects'][a]:.2f})"
        for a, s in sorted(r["discovered"].items(), key=lambda kv: -kv[1])
      )
      or "(none)"
    )
    top = f"{r['jacobian_top']} ({r['jacobian_top_effect']:.2f})"
    cells.append((r["output"], top, r["discovered_top"], disc))
  header = "output | Jacobian's top action (effect) | discovered top | discovered parents (score)"
  lines += table(header, cells)
  legs = res.get("cross_leg")
  if legs:
    lines += [
      "",
      "Discovered edges between the legs (the torso couples them):",
      "",
      *table(
        "action | output | discovered score | Jacobian effect",
        [(e["action"], e["output"], f"{e['score']:.2f}", f"{e['effect']:.3f}") for e in legs],
      ),
    ]
  return "\n".join(lines) + "\n"


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["hopper", "walker2d"])
  p.add_argument("--states", type=int, default=1024)
  p.add_argument(
    "--steps", type=int, default=16, help="rollout length; states are taken at every step"
  )
  p.add_argument("--effect-threshold", type=float, default=0.1)
  p.add_argument("--seed", type=int, default=0)
  args = p.parse_args()
  from c2net_jax.cli.common import setup_jax

  setup_jax()
  import envs
  from c2net_jax import storage
  from c2net_jax.graph import CausalGraph

  for name in args.envs:
    path = RESULTS / name / "graph.json"
    if not path.exists():
      raise SystemExit(
        f"error: {path} not found (run experiments/discover_envs.py --envs {name} first)"
      )
    graph = CausalGraph.load(path)
    env = envs.make(name)
    effect, info = local_effects(env, args.states, args.steps, args.seed)
    res = compare(graph, effect, env.spec, args.effect_threshold)
    res["cross_leg"] = cross_leg(res) if name == "walker2d" else []
    storage.write_json(
      RESULTS / name / "mjx_check.json",
      {
        "env": name,
        **info,
        "effect_threshold": args.effect_threshold,
        "effect": effect.tolist(),
        **res,
      },
    )
    storage.write_text(
      RESULTS / name / "mjx_check.md", markdown(name, res, info, args.effect_threshold)
    )
    print(
      f"{name}: precision {res['precision']:.2f} recall {res['recall']:.2f} top-parent agreement "
      f"{res['top_parent_agreement']:.0%} spearman {res['spearman_score_vs_effect']:.2f} "
      f"({info['states_used']} states, {info['seconds']:.0f} s)",
      flush=True,
    )


if __name__ == "__main__":
  main()
