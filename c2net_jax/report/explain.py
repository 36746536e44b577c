"""Explanations of a corrected policy: which variables carry its actions' effect on the return, and
why the corrected policy chose its action rather than another.

From a finished pipeline run (`run_dir.RunDir`): the discovered graph, the NCM fitted on it, the
linear SCM of the NCM's significant edges (if the run has one) and the (lambda, tau) it reported.

- `subgraph`: the explanatory causal subgraph, the graph's edges whose NCM edge weight (normalised
  per output, as `ncm.evaluation.significant_adjacency`) exceeds a threshold, grouped into state, action
  and reward variables; `action_paths` unrolls it over a few steps into the paths from each action
  to each reward (a_t -> s_t+1 -> ... -> r), ranked by the product of their edge weights.
- `decision`: at one state, the raw and the corrected action, the weight of every action dimension
  on every reward variable that the correction used, and the gain it gave each dimension.
- `contrast`: "why a and not b": the NCM's predicted return of both actions, the first-order share
  of each action dimension in the difference (sum_k m_k W(s)[j, k] (a_j - b_j)) and the causal paths
  of the dimensions that make it.
- `counterfactual`: the linear SCM's next state and rewards, and the NCM's returns, had one action
  dimension taken another value (an intervention on the learned model, not on the simulator).

Everything is computed on the host from the fitted models; nothing here changes the rollout.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.evaluate import correct as correct_lib
from c2net_jax import identity
from c2net_jax.ncm.evaluation import normalized_edge_weights

GROUPS = ("state", "action", "reward")


@dataclasses.dataclass(frozen=True)
class Explainer:
  """What an explanation reads from a pipeline run (see `load`)."""

  spec: Any
  fitted: Any  # ncm.FittedNCM
  state_model: Any  # ncm.evaluation.LinearSCM or None
  lam: float
  tau: float
  mode: str
  weighting: str
  mix: np.ndarray  # [R] the reward selection m

  @property
  def graph(self):
    return self.fitted.graph


def load(run_dir: str | Path) -> tuple[Explainer, Path]:
  """The explainer of a finished pipeline run and the policy directory it corrected.

  The correction is the one the run reported on held-out seeds (`heldout_arm`: its chosen setting,
  or its best corrected arm when lambda = 0 was chosen). The NCM and the linear SCM must belong to
  the run's env (`identity.check`)."""
  import envs
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.ncm.evaluation import LinearSCM
  from c2net_jax.run_dir import RunDir

  run = RunDir(run_dir)
  summary = run.summary()
  ev = summary["config"]["eval"]
  arm = summary["heldout_arm"]
  fitted = FittedNCM.load(run.ncm())
  spec = envs.spec(summary["config"]["env"])
  env_id = identity.of_spec(spec)
  identity.check(str(run.ncm()), fitted.identity, f"the run {run.root}", env_id)
  scm = LinearSCM.load(run.state_model()) if run.state_model().is_file() else None
  if scm is not None:
    identity.check(str(run.state_model()), scm.identity, f"the run {run.root}", env_id)
  explainer = Explainer(
    spec=spec,
    fitted=fitted,
    state_model=scm,
    lam=float(arm["lam"]),
    tau=float(arm["tau"]),
    mode=ev["mode"],
    weighting=ev["weighting"],
    mix=correct_lib.reward_mix(spec, ev["reward"]),
  )
  return explainer, run.policy()


def _group(graph, name: str, is_input: bool) -> str:
  if is_input:
    return "state" if graph.input_names.index(name) < graph.n_state else "action"
  return "state" if graph.output_names.index(name) < graph.n_state else "reward"


def subgraph(graph, edge_weights: np.ndarray, threshold: float = 0.1) -> dict[str, Any]:
  """The edges with normalised NCM edge weight > `threshold`, as JSON-ready nodes and edges.

  Nodes are named as the env names them (`next_x` is x at t+1) and carry their group."""
  if not 0.0 <= threshold < 1.0:
    raise ValueError(f"threshold must be in [0, 1), got {threshold}")
  w = normalized_edge_weights(edge_weights, graph.adjacency)
  keep = np.argwhere(np.asarray(graph.adjacency, bool) & (w > threshold))
  edges = sorted(
    (
      {
        "source": graph.input_names[j],
        "target": graph.output_names[i],
        "weight": float(w[j, i]),
        "score": float(graph.score[j, i]),
      }
      for j, i in keep
    ),
    key=lambda e: -e["weight"],
  )
  nodes = {}
  for e in edges:
    nodes.setdefault(e["source"], _group(graph, e["source"], True))
    nodes.setdefault(e["target"], _group(graph, e["target"], False))
  return {
    "threshold": threshold,
    "nodes": [{"name": n, "group": g} for n, g in nodes.items()],
    "edges": edges,
  }


def action_paths(
  graph, edge_weights: np.ndarray, steps: int = 2, threshold: float = 0.1, beam: int = 64
) -> list[dict[str, Any]]:
  """Paths a_t -> s_t+1 -> ... -> r_t+k (k < `steps`) through edges above `threshold`, each with the
  product of its normalised edge weights, strongest first (a beam of `beam` partial paths per step)."""
  if steps < 1:
    raise ValueError(f"steps must be >= 1, got {steps}")
  w = np.where(
    np.asarray(graph.adjacency, bool), normalized_edge_weights(edge_weights, graph.adjacency), 0.0
  )
  w = np.where(w > threshold, w, 0.0)
  n_state = graph.n_state
  done: list[dict[str, Any]] = []
  # A partial path ends at an input index (an action at step 0, a state at later steps).
  frontier = [([graph.input_names[j]], j, 1.0) for j in range(n_state, len(graph.input_names))]
  for step in range(steps):
    grown = []
    for names, j, strength in frontier:
      for i in np.flatnonzero(w[j]):
        s = strength * float(w[j, i])
        out = graph.output_names[i]
        if i >= n_state:  # a reward of step t + step
          done.append(
            {
              "action": names[0],
              "reward": out,
              "step": step,
              "path": names + [_at(out, step)],
              "strength": s,
            }
          )
        else:  # next state: an input of the following step
          grown.append((names + [_at(graph.input_names[i], step + 1)], int(i), s))
    frontier = sorted(grown, key=lambda p: -p[2])[:beam]
  return sorted(done, key=lambda p: -p["strength"])


def _at(name: str, step: int) -> str:
  return name if step == 0 else f"{name}[t+{step}]"


def _corrected(ex: Explainer, W: np.ndarray, action: np.ndarray) -> dict[str, np.ndarray]:
  c = correct_lib.causal_weight_vector(
    jnp.asarray(W), jnp.asarray(ex.mix), jnp.asarray(action), ex.weighting
  )
  gains = correct_lib.action_gains(c, ex.lam, ex.tau)
  corrected = correct_lib.correct_action(jnp.asarray(action), c, ex.lam, ex.tau)
  return {"c": np.asarray(c), "gains": np.asarray(gains), "corrected": np.asarray(corrected)}


def used_weights(ex: Explainer, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
  """The W [A, R] the correction uses at this state: the run's precomputed W, or W(s, a) in mode state."""
  if ex.mode == "state":
    return ex.fitted.weights(obs, action)
  return np.asarray(ex.fitted.precomputed_weights)


def decision(ex: Explainer, obs: np.ndarray, action: np.ndarray) -> dict[str, Any]:
  """Raw and corrected action at state `obs`, per dimension: its weights on each reward variable,
  its causal weight c_i on the selected reward and the gain the correction gave it."""
  spec = ex.spec
  action = np.asarray(action, np.float32)
  W = used_weights(ex, obs, action)
  r = _corrected(ex, W, action)
  dims = []
  for j, name in enumerate(spec.action_names):
    g = float(r["gains"][j])
    dims.append(
      {
        "action": name,
        "raw": float(action[j]),
        "corrected": float(r["corrected"][j]),
        "gain": g,
        "change": "amplified" if g > 1 else "damped" if g < 1 else "unchanged",
        "c": float(r["c"][j]),
        "weights": {k: float(W[j, i]) for i, k in enumerate(spec.reward_names)},
      }
    )
  return {
    "lam": ex.lam,
    "tau": ex.tau,
    "mode": ex.mode,
    "weighting": ex.weighting,
    "reward_mix": dict(zip(spec.reward_names, ex.mix.tolist())),
    "W": W.tolist(),
    "raw_action": action.tolist(),
    "corrected_action": r["corrected"].tolist(),
    "dims": dims,
  }


def predicted_returns(ex: Explainer, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
  """[R] the NCM ensemble's predicted discounted return of each component after (obs, action)."""
  predict = ex.fitted.predict_fn
  out = jax.vmap(predict, in_axes=(0, None, None))(
    ex.fitted.params, jnp.asarray(obs, jnp.float32), jnp.asarray(action, jnp.float32)
  )
  return np.asarray(jnp.mean(out, axis=0))


def contrast(
  ex: Explainer,
  obs: np.ndarray,
  a: np.ndarray,
  b: np.ndarray,
  paths: Sequence[dict[str, Any]] = (),
  top: int = 3,
) -> dict[str, Any]:
  """Why `a` and not `b` at `obs`: both actions' predicted returns, each dimension's first-order share
  of the difference (W(s) at b, mixed by the reward selection) and the strongest causal paths of the
  `top` dimensions with the largest share."""
  spec = ex.spec
  a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
  ga, gb = predicted_returns(ex, obs, a), predicted_returns(ex, obs, b)
  Ws = ex.fitted.weights(obs, b)  # [A, R] at the alternative
  share = (Ws @ ex.mix) * (a - b)
  order = [int(j) for j in np.argsort(-np.abs(share))]
  dims = [
    {
      "action": spec.action_names[j],
      "a": float(a[j]),
      "b": float(b[j]),
      "share": float(share[j]),
      "paths": _relevant_paths(paths, spec, Ws, ex.mix, j)[:3],
    }
    for j in order[:top]
    if share[j] != 0
  ]
  return {
    "predicted_return_a": dict(zip(spec.reward_names, ga.tolist())),
    "predicted_return_b": dict(zip(spec.reward_names, gb.tolist())),
    "selected_a": float(ga @ ex.mix),
    "selected_b": float(gb @ ex.mix),
    "first_order_difference": float(share.sum()),
    "dims": dims,
  }


def _relevant_paths(paths, spec, W: np.ndarray, mix: np.ndarray, j: int) -> list[dict[str, Any]]:
  """Action j's paths, ranked by path strength times |W[j, k] m_k| of the reward k they end in (a
  strong path into a reward the action barely moves explains little)."""
  name = spec.action_names[j]
  effect = {k: abs(float(W[j, i] * mix[i])) for i, k in enumerate(spec.reward_names)}
  top = max(effect.values()) or 1.0
  mine = [
    {**p, "relevance": p["strength"] * effect[p["reward"]] / top}
    for p in paths
    if p["action"] == name
  ]
  return sorted(mine, key=lambda p: -p["relevance"])


def counterfactual(
  ex: Explainer, obs: np.ndarray, action: np.ndarray, dim: int, value: float, top: int = 5
) -> dict[str, Any]:
  """The learned models' answer to "had action dimension `dim` been `value`": the linear SCM's next
  state and rewards (the `top` most changed next-state variables) and the NCM's predicted returns."""
  spec = ex.spec
  if not 0 <= dim < spec.action_size:
    raise ValueError(f"action dimension {dim} out of range (the env has {spec.action_size})")
  action = np.asarray(action, np.float32)
  cf = action.copy()
  cf[dim] = value
  out: dict[str, Any] = {
    "action": spec.action_names[dim],
    "actual": float(action[dim]),
    "intervened": float(value),
    "predicted_return_actual": dict(
      zip(spec.reward_names, predicted_returns(ex, obs, action).tolist())
    ),
    "predicted_return_intervened": dict(
      zip(spec.reward_names, predicted_returns(ex, obs, cf).tolist())
    ),
  }
  if ex.state_model is None:
    out["next_state"] = None
    return out
  y0 = ex.state_model.predict(np.concatenate([obs, action])[None])[0]
  y1 = ex.state_model.predict(np.concatenate([obs, cf])[None])[0]
  n = spec.obs_size
  moved = np.argsort(-np.abs(y1[:n] - y0[:n]))[:top]
  out["next_state"] = [
    {"variable": spec.state_names[i], "actual": float(y0[i]), "intervened": float(y1[i])}
    for i in moved
  ]
  out["reward"] = {
    k: {"actual": float(y0[n + i]), "intervened": float(y1[n + i])}
    for i, k in enumerate(spec.reward_names)
  }
  return out


def state_at(env, policy_fn, params, seed: int, episode: int, step: int) -> np.ndarray:
  """The observation at `step` of episode `episode` of the uncorrected policy (reset key
  fold_in(PRNGKey(seed), episode), the policy's keys split from it); ValueError if the episode
  ended before `step`."""
  if episode < 0 or step < 0:
    raise ValueError(f"--episode and --step must be >= 0, got {episode} and {step}")
  if step >= env.spec.episode_length:  # the episode is truncated there
    raise ValueError(
      f"episode {episode} ends at step {env.spec.episode_length}, before step {step}"
    )
  key = jax.random.fold_in(jax.random.PRNGKey(seed), episode)
  reset_key, policy_key = jax.random.split(key)

  @jax.jit
  def run(reset_key, policy_key):
    state = env.reset(reset_key)

    def body(st, k):
      nxt = env.step(st, policy_fn(params, st.obs, k))
      return nxt, nxt.done

    state, done = jax.lax.scan(body, state, jax.random.split(policy_key, max(step, 1))[:step])
    return state.obs, done

  obs, done = run(reset_key, policy_key)
  done = np.asarray(done)
  if done.any():
    raise ValueError(
      f"episode {episode} ends at step {int(np.argmax(done)) + 1}, before step {step}"
    )
  return np.asarray(obs)


def text(dec: dict[str, Any], con: dict[str, Any], cf: dict[str, Any] | None = None) -> str:
  """A short readable account of one decision, its contrast and (optionally) a counterfactual."""
  lines = [
    f"Correction lambda={dec['lam']:g}, tau={dec['tau']:g} ({dec['mode']} weights, "
    f"{dec['weighting']} weighting).",
  ]
  for d in dec["dims"]:
    pct = 100 * (d["gain"] - 1)
    weights = ", ".join(f"{k} {v:+.4g}" for k, v in d["weights"].items())
    lines.append(
      f"- {d['action']}: {d['raw']:+.3f} -> {d['corrected']:+.3f}, {d['change']}"
      + (f" ({pct:+.1f} %)" if d["change"] != "unchanged" else "")
      + f"; causal weight c {d['c']:+.4g}; weights: {weights}"
    )
  lines.append(
    f"Why the corrected action and not the uncorrected one: predicted return {con['selected_a']:.3f} "
    f"vs {con['selected_b']:.3f} (first-order difference {con['first_order_difference']:+.4g})."
  )
  for d in con["dims"]:
    via = "; ".join(" -> ".join(p["path"]) + f" ({p['strength']:.2f})" for p in d["paths"])
    lines.append(
      f"- {d['action']} {d['b']:+.3f} -> {d['a']:+.3f} contributes {d['share']:+.4g}"
      + (f" via {via}" if via else "")
    )
  if cf is not None:
    ra, ri = cf["predicted_return_actual"], cf["predicted_return_intervened"]
    total = sum(ri.values()) - sum(ra.values())
    lines.append(
      f"Had {cf['action']} been {cf['intervened']:+.3f} instead of {cf['actual']:+.3f}: predicted "
      f"return changes by {total:+.4g}"
      + (
        "; next state: "
        + ", ".join(
          f"{s['variable']} {s['actual']:+.3f} -> {s['intervened']:+.3f}" for s in cf["next_state"]
        )
        if cf.get("next_state")
        else ""
      )
      + "."
    )
  return "\n".join(lines) + "\n"


def to_dot(sub: dict[str, Any]) -> str:
  """Graphviz DOT of a `subgraph`: state, action and reward nodes in their own clusters."""
  colours = {"state": "#4c72b0", "action": "#dd8452", "reward": "#55a868"}
  lines = ["digraph explanation {", "  rankdir=LR;"]
  for g in GROUPS:
    names = [n["name"] for n in sub["nodes"] if n["group"] == g]
    if names:
      lines.append(f'  subgraph cluster_{g} {{ label="{g}"; color="{colours[g]}";')
      lines += [f'    "{n}" [color="{colours[g]}"];' for n in names]
      lines.append("  }")
  for e in sub["edges"]:
    width = 0.5 + 3 * e["weight"]
    lines.append(
      f'  "{e["source"]}" -> "{e["target"]}" [penwidth={width:.2f}, label="{e["weight"]:.2f}"];'
    )
  return "\n".join(lines + ["}"]) + "\n"


def draw_paths(paths: Sequence[dict[str, Any]], path: str | Path, top: int = 12) -> list[Path]:
  """The `top` strongest action-to-reward paths unrolled over time (columns t, t+1, ...; line width
  = path strength), as PNG and SVG beside each other (`path` without suffix)."""
  import io

  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  from c2net_jax import storage

  chosen = list(paths[:top])
  columns: list[list[str]] = []
  for p in chosen:
    for k, name in enumerate(p["path"]):
      while len(columns) <= k:
        columns.append([])
      if name not in columns[k]:
        columns[k].append(name)
  fig, ax = plt.subplots(
    figsize=(3 + 2.6 * max(len(columns), 1), 1 + 0.45 * max(map(len, columns), default=1))
  )
  pos = {}
  for k, names in enumerate(columns):
    for r, name in enumerate(names):
      pos[(k, name)] = (k, -r)
  for p in chosen:
    pts = [pos[(k, n)] for k, n in enumerate(p["path"])]
    xs, ys = zip(*pts)
    ax.plot(xs, ys, "-", color="#888", lw=0.5 + 4 * p["strength"], alpha=0.7, zorder=1)
  colour = {"a": "#dd8452", "s": "#4c72b0", "r": "#55a868"}
  ends = {(len(p["path"]) - 1, p["path"][-1]) for p in chosen}
  for (k, name), (x, y) in pos.items():
    kind = "a" if k == 0 else "r" if (k, name) in ends else "s"
    ax.scatter([x], [y], s=60, color=colour[kind], zorder=2)
    ax.annotate(name, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8)
  ax.set_xticks(range(len(columns)), [f"t+{k}" if k else "t" for k in range(len(columns))])
  ax.set_yticks([])
  ax.set_title("Strongest causal paths from actions to rewards (line width = path strength)")
  for side in ("top", "right", "left"):
    ax.spines[side].set_visible(False)
  out = []
  for fmt in ("png", "svg"):
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=110, bbox_inches="tight")
    out.append(storage.atomic_write_bytes(Path(path).with_suffix(f".{fmt}"), buf.getvalue()))
  plt.close(fig)
  return out


# --- for the report page ---------------------------------------------------------------------------


def written(run_dir: str | Path) -> dict[str, Any] | None:
  """The explanation `c2net explain` wrote to RUN/explain/, as the report page shows it:
  {"text", "source", "paths_svg" (the SVG's path, or None)}; None when there is none."""
  d = Path(run_dir) / "explain"
  if not (d / "explanation.md").is_file():
    return None
  svg = d / "causal_paths.svg"
  return {
    "text": (d / "explanation.md").read_text(),
    "source": "RUN/explain/ (written by c2net explain)",
    "paths_svg": svg if svg.is_file() else None,
  }


def page_explanation(
  run_dir: str | Path,
  episode: int = 0,
  step: int = 100,
  seed: int = 0,
  unroll: int = 2,
  threshold: float = 0.1,
) -> dict[str, Any]:
  """One decision of a finished run explained for the report page: {"text", "source", "paths_svg"
  (the SVG's bytes, or None)}. The state is step `step` of episode `episode` (reset seed `seed`),
  or the episode's initial state when it ends first; it rolls the policy out in the MJX env (a
  compile). `unroll` and `threshold` shape the causal paths (`action_paths`)."""
  import tempfile

  import envs
  from c2net_jax.training.policy import load_policy

  ex, policy_dir = load(run_dir)
  if not ((Path(policy_dir) / "spec.json").is_file() or Path(policy_dir).is_file()):
    raise ValueError(
      f"the run's policy {policy_dir} (summary.json config.policy) is not a train run here; "
      "run from the directory the pipeline ran in, or leave the explanation out (--no-explain)"
    )
  env = envs.make(ex.spec.name)
  policy_fn, params, _ = load_policy(policy_dir, expect_spec=env.spec)
  note = ""
  try:
    obs = state_at(env, policy_fn, params, seed, episode, step)
  except ValueError as e:  # the episode ended first: explain its initial state
    step, note = 0, f" ({e}; its initial state is explained)"
    obs = state_at(env, policy_fn, params, seed, episode, 0)
  raw = np.asarray(policy_fn(params, obs, jax.random.PRNGKey(0)))
  dec = decision(ex, obs, raw)
  paths = action_paths(ex.graph, ex.fitted.edge_weights, unroll, threshold)
  con = contrast(ex, obs, np.asarray(dec["corrected_action"], np.float32), raw, paths)
  with tempfile.TemporaryDirectory() as tmp:
    drawn = draw_paths(paths, Path(tmp) / "causal_paths") if paths else []
    svg_bytes = next((p.read_bytes() for p in drawn if p.suffix == ".svg"), None)
  return {
    "text": f"Episode {episode} (reset seed {seed}), step {step}{note}.\n\n" + text(dec, con),
    "source": "computed for this page (c2net_jax.report.explain)",
    "paths_svg": svg_bytes,
  }
