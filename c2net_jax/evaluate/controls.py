"""Placebo controls for the correction: re-weightings of the same strength that carry no causal knowledge.

A corrected policy can gain from any re-weighting of its action dimensions (a falling hopper gains
from damping almost anything). To attribute a gain to the causal weights W, the sweep runs control
weightings beside them, in the same compiled call, from the same initial states and policy noise:
  permuted-<p>   W's action rows permuted (every non-identity permutation for d <= 4, else a sample)
  negated        -W
  random-<k>     i.i.d. normal weights with W's mean and spread
and, given the transitions W was fitted on (`data_controls`), two that keep some knowledge but not
the NCM's:
  regression     each return component regressed (least squares) on the state and on the actions
                 that have a path to it in W's graph: W's sparsity pattern without the GNN
  random-graph   an NCM of the same config fitted on a random graph with the same number of parents
                 per output: the GNN without the discovered structure
Each weighting (the causal one and every control) gets the same lambda x tau grid, chooses its own
setting on the validation seeds by the sweep's rule (`sweep.select_and_report`) and is reported on
the held-out seeds against the uncorrected arm. The causal arm's reported result is then compared with
each control's, episode by episode (they share initial states), and a verdict sentence says whether
the gain is attributable to the causal weights: only when the causal arm beats every control with a
95 % CI of the difference above zero. These CIs are over the episodes of one policy (within-policy).
Controls apply to precomputed weights (mode "precomputed"), to one policy or to several of one
network at once (a run's snapshots, `sweep_snapshots_with_controls`).

A control that changes no action is no placebo: its every arm is the uncorrected policy, so it would
"match" any causal arm that loses and "lose" to any that gains. Weights that are all zero do this at
every lambda, tau and weighting (the NCM fitted on a random graph can attribute nothing to any
action), so `data_controls` redraws that graph (at most `RANDOM_GRAPH_FITS` fits, each draw noted) and
leaves the control out, noted, when every fit is inert; all-zero weights given to the sweep are left
out before it runs, and a control whose every corrected arm reproduces the uncorrected arm on the
validation and held-out episodes (`inert`) is left out after it. Each left-out control is recorded
with its reason under the result's "excluded" and named in the verdict sentence, and takes no part
in the verdict. `screen` applies the same rule to a sweep recorded before it existed.
"""

from __future__ import annotations

import itertools
from typing import Any, Sequence

import numpy as np

from c2net_jax.evaluate import stats
from c2net_jax.evaluate.sweep import (
  SweepConfig,
  run_snapshots,
  run_validation_and_heldout,
  select_and_report,
  take_leading,
)
from envs.spec import EnvSpec

MAX_ALL_PERMUTATIONS = 4  # d <= this: every non-identity permutation of the action rows
RANDOM_GRAPH_FITS = (
  3  # NCM fits the random-graph control may take to get weights that are not all zero
)
ZERO_WEIGHTS = "its weights are all zero, so the correction leaves every action unchanged"
INERT_ARMS = (
  "every corrected arm reproduced the uncorrected arm on validation and held-out episodes"
)


def control_weights(
  W: np.ndarray, seed: int = 0, num_permutations: int = 8, num_random: int = 2
) -> list[tuple[str, np.ndarray]]:
  """The control weightings of W [action, reward] as (label, W') pairs (see the module docstring)."""
  W = np.asarray(W, np.float32)
  d = W.shape[0]
  rng = np.random.default_rng(seed)
  identity = tuple(range(d))
  if d <= MAX_ALL_PERMUTATIONS:
    perms = [p for p in itertools.permutations(range(d)) if p != identity]
  else:
    perms, seen = [], {identity}
    while len(perms) < num_permutations:
      p = tuple(int(i) for i in rng.permutation(d))
      if p not in seen:
        seen.add(p)
        perms.append(p)
  out = [
    (f"permuted-{''.join(map(str, p)) if d <= 10 else i}", W[list(p)]) for i, p in enumerate(perms)
  ]
  out.append(("negated", -W))
  for k in range(num_random):
    out.append((f"random-{k}", rng.normal(W.mean(), W.std() or 1.0, W.shape).astype(np.float32)))
  return out


def regression_weights(data, W: np.ndarray, ridge: float = 1e-6) -> np.ndarray:
  """[A, R] least-squares coefficients of each discounted return component on (1, state, the actions
  j with W[j, k] != 0), in return units per action unit like W; 0 where W is 0."""
  W = np.asarray(W)
  s = np.asarray(data.obs, np.float64)
  a = np.asarray(data.action, np.float64)
  G = np.asarray(data.returns, np.float64)
  if a.shape[1] != W.shape[0] or G.shape[1] != W.shape[1]:
    raise ValueError(
      f"transitions with {a.shape[1]} actions and {G.shape[1]} rewards do not fit W of shape {W.shape}"
    )
  out = np.zeros(W.shape, np.float32)
  for k in range(W.shape[1]):
    cols = np.flatnonzero(W[:, k] != 0)
    X = np.concatenate([np.ones((len(s), 1)), s, a[:, cols]], axis=1)
    mu, sd = X.mean(0), X.std(0)
    sd[0], mu[0] = 1.0, 0.0
    sd[sd == 0] = 1.0
    Z = (X - mu) / sd
    beta = np.linalg.solve(Z.T @ Z + ridge * len(Z) * np.eye(Z.shape[1]), Z.T @ G[:, k])
    out[cols, k] = (beta[1 + s.shape[1] :] / sd[1 + s.shape[1] :]).astype(np.float32)
  return out


def random_graph(graph, seed: int = 0):
  """`graph` with each output's parents replaced by as many inputs drawn uniformly at random (the
  discovered edge count per output kept, its structure not)."""
  import dataclasses

  rng = np.random.default_rng(seed)
  adjacency = np.zeros_like(graph.adjacency, dtype=bool)
  n_in = adjacency.shape[0]
  for i, k in enumerate(graph.adjacency.sum(0)):
    adjacency[rng.choice(n_in, size=int(k), replace=False), i] = True
  score = np.where(adjacency, graph.score.max(initial=1.0), 0.0).astype(graph.score.dtype)
  pvalue = np.where(adjacency, 0.0, 1.0).astype(graph.pvalue.dtype)
  meta = {**graph.meta, "random_graph_seed": seed}
  return dataclasses.replace(graph, adjacency=adjacency, score=score, pvalue=pvalue, meta=meta)


def random_graph_with_path(graph, seed: int = 0, horizon: int = 1, tries: int = 1000):
  """`random_graph(graph, s)` for the first s = seed, seed + 1, ... in which some action reaches a
  reward within `horizon` steps (recorded as `random_graph_seed`). A graph without such a path
  attributes no return to any action, so it would be no placebo: with few parents per reward among
  many inputs (humanoid: 244 state dims, 17 actions) most draws have none."""
  from c2net_jax.ncm import NoActionRewardPath, build_topology

  for s in range(seed, seed + tries):
    shuffled = random_graph(graph, s)
    try:
      build_topology(shuffled, horizon)
    except NoActionRewardPath:
      continue
    return shuffled
  raise ValueError(
    f"no random graph with the discovered edge counts per output (seeds {seed}-{seed + tries - 1}) "
    f"lets an action reach a reward within horizon {horizon}"
  )


def inert_weights(W) -> bool:
  """Whether W' is all zero: c = W' m is then 0, so every lambda, tau and weighting leaves the action as is."""
  return not np.any(np.asarray(W))


def data_controls(
  fitted, data, seed: int = 0, progress_fn=None, fits: int = RANDOM_GRAPH_FITS
) -> list[tuple]:
  """The controls that need the transitions: `regression` and `random-graph` (one more NCM fit,
  with `fitted`'s config and ensemble size, on `random_graph_with_path(fitted.graph, seed)`).

  An NCM whose weights are all zero (`inert_weights`) is no placebo: the graph is drawn again from
  the next seed, at most `fits` fits in all. A redrawn control is `("random-graph", W', note)`; where
  every fit is inert it is `("random-graph", None, note)`, which the sweep records as excluded.
  """
  from c2net_jax.ncm import fit_ncm

  W = fitted.precomputed_weights
  discarded, draw = [], seed
  for _ in range(fits):
    graph = random_graph_with_path(fitted.graph, draw, fitted.config.horizon)
    draw = graph.meta["random_graph_seed"]
    shuffled = fit_ncm(data, graph, fitted.config, seeds=fitted.seeds, progress_fn=progress_fn)
    weights = np.asarray(shuffled.precomputed_weights, np.float32)
    if not inert_weights(weights):
      break
    discarded.append(draw)
    draw += 1
  else:
    weights = None
  out = [("regression", regression_weights(data, W))]
  if not discarded:
    return out + [("random-graph", weights)]
  seeds = ", ".join(map(str, discarded))
  note = (
    f"the NCM fitted on the random graph of seed {seeds} attributed nothing to any action (weights "
    f"all zero) and was redrawn; used seed {draw}"
    if weights is not None
    else f"not run: the NCMs fitted on the random graphs of seeds {seeds} ({fits} fits) all have "
    "weights that are all zero"
  )
  if progress_fn is not None:
    progress_fn("note", {"message": f"random-graph control: {note}"})
  return out + [("random-graph", weights, note)]


def _arms(sweep: SweepConfig, n_weightings: int) -> tuple[list[float], list[float], list[int]]:
  """Arm 0 uncorrected, then the grid once per weighting; returns (lams, taus, weighting of each arm)."""
  lams, taus = sweep.arms()
  grid_l, grid_t = lams[1:], taus[1:]
  all_l, all_t, owner = [0.0], [1.0], [0]
  for g in range(n_weightings):
    all_l += grid_l
    all_t += grid_t
    owner += [g] * len(grid_l)
  return all_l, all_t, owner


def choose_and_report(
  val: dict[str, np.ndarray],
  test: dict[str, np.ndarray],
  spec: EnvSpec,
  sweep: SweepConfig,
  rollout,
  labels: Sequence[str],
  state_model=None,
  excluded: dict[str, str] | None = None,
) -> dict[str, Any]:
  """Per weighting: `select_and_report` on its own arms (arm 0 and its grid), then the causal arm
  (`labels[0]`) against each control, less the inert ones (`screened`; `excluded`: controls left out
  before the sweep, with their reasons). `val` chooses, `test` reports."""
  n_grid = len(sweep.arms()[0]) - 1
  per, reported_returns = {}, {}
  for g, label in enumerate(labels):
    arms = [0] + list(range(1 + g * n_grid, 1 + (g + 1) * n_grid))
    result = select_and_report(
      take_leading(val, arms), take_leading(test, arms), spec, sweep, rollout, state_model
    )
    per[label] = result
    reported = result["heldout_arm"]
    k = next(
      i
      for i, arm in enumerate(zip(*sweep.arms()))
      if i and arm == (reported["lam"], reported["tau"])
    )
    reported_returns[label] = test["returns"][arms[k]].sum(-1)
  causal = labels[0]
  versus = {
    label: stats.compare(reported_returns[label], reported_returns[causal]) for label in labels[1:]
  }
  results = {label: _without_curves(per[label]) for label in labels[1:]}
  return {"causal": per[causal], **screened(per[causal], results, versus, excluded)}


def inert(result: dict[str, Any]) -> bool:
  """Whether a weighting's `select_and_report` result changed nothing: every corrected arm's mean
  return on the validation and on the held-out episodes equals the uncorrected arm's."""
  first, *rest = result["grid"]
  return bool(rest) and all(
    g["val_mean"] == first["val_mean"] and g["heldout_mean"] == first["heldout_mean"] for g in rest
  )


def screened(
  causal: dict[str, Any],
  results: dict[str, dict[str, Any]],
  versus: dict[str, dict[str, Any]],
  excluded: dict[str, str] | None = None,
) -> dict[str, Any]:
  """The controls part of a result: the inert controls (`inert`) moved from `results` and `versus`
  to "excluded" (beside those in `excluded`, left out before the sweep), and the verdict over the rest."""
  out = dict(excluded or {})
  out.update({label: INERT_ARMS for label, r in results.items() if label not in out and inert(r)})
  kept = {label: r for label, r in results.items() if label not in out}
  vs = {label: v for label, v in versus.items() if label not in out}
  return {
    "controls": kept,
    "causal_vs_control": vs,
    "verdict": verdict(causal, vs, kept, out),
    **({"excluded": out} if out else {}),
  }


def screen(sweep: dict[str, Any]) -> dict[str, Any]:
  """A recorded sweep result (`as_sweep_result`'s shape, or one snapshot's) with `screened` applied:
  a sweep recorded before inert controls were left out gets the controls and verdict a rerun gives."""
  part = sweep["controls"]
  zero = {
    label: ZERO_WEIGHTS
    for label, w in part.get("control_weights", {}).items()
    if label in part["controls"] and inert_weights(w)
  }
  excluded = {**part.get("excluded", {}), **zero}
  again = screened(sweep, part["controls"], part["causal_vs_control"], excluded)
  return {**sweep, "controls": {**part, **again}}


def _without_curves(result: dict[str, Any]) -> dict[str, Any]:
  """A control's result less its per-step curves: the figures plot the causal arm's only, and a
  sweep's controls would otherwise hold most of its file."""
  return {k: v for k, v in result.items() if k != "curves"}


def verdict(
  causal: dict[str, Any],
  versus: dict[str, dict[str, Any]],
  controls: dict[str, dict[str, Any]],
  excluded: dict[str, str] | None = None,
) -> dict[str, Any]:
  """Whether the causal arm's held-out gain is attributable to the causal weights, as data and a
  sentence; `excluded` controls (label: reason) take no part and are named."""
  out = _verdict(causal, versus, controls)
  if excluded:
    out["sentence"] += (
      " Excluded as no placebo: "
      + "; ".join(f"{label} ({why})" for label, why in excluded.items())
      + "."
    )
  return out


def _verdict(
  causal: dict[str, Any], versus: dict[str, dict[str, Any]], controls: dict[str, dict[str, Any]]
) -> dict[str, Any]:
  if not versus:
    return {"attributable": False, "sentence": "No controls were run."}
  h = causal["heldout"]["return"]
  worst = min(versus, key=lambda c: versus[c]["diff_mean"])  # the strongest control
  v = versus[worst]
  gap = f"{v['diff_mean']:+.2f} [{v['diff_ci'][0]:.2f}, {v['diff_ci'][1]:.2f}]"
  if not causal["chosen"]["correction_helps_on_validation"]:
    sentence = (
      "No causal setting beat the uncorrected policy on validation seeds (lambda = 0 chosen), so there is no "
      "gain to attribute."
    )
    return {"attributable": False, "strongest_control": worst, "sentence": sentence}
  if h["diff_ci"][0] > 0 and all(c["diff_ci"][0] > 0 for c in versus.values()):
    sentence = (
      f"Attributable to the causal weights: the causal arm beats every one of {len(versus)} controls "
      f"(strongest control: {worst}, causal minus control {gap}; within-policy 95 % CIs)."
    )
    return {"attributable": True, "strongest_control": worst, "sentence": sentence}
  matched = [name for name, c in versus.items() if c["diff_ci"][0] <= 0]
  helped = [name for name in matched if controls[name]["chosen"]["correction_helps_on_validation"]]
  sentence = (
    f"Not attributable to the causal weights: {len(matched)} of {len(versus)} controls matched or beat the "
    f"causal arm (strongest: {worst}, causal minus control {gap}; {len(helped)} of them also chose a setting "
    f"on validation)."
  )
  return {
    "attributable": False,
    "strongest_control": worst,
    "matched": matched,
    "sentence": sentence,
  }


def _weighting_arms(W, controls, sweep: SweepConfig):
  """(labels, run, extra, per-arm weights [A, d, R], lams, taus): arm 0 uncorrected, then W's grid,
  then each control's. `controls`: (label, W') or (label, W', note) entries, None for
  `control_weights(W)`; W' None or all zero is left out. `run`: the (label, W') pairs that run;
  `extra`: {"excluded": {label: reason}, "notes": {label: note}}, only the keys that apply."""
  if controls is None:
    controls = control_weights(W)
  labels = ["causal"] + [c[0] for c in controls]
  if len(set(labels)) != len(labels):
    raise ValueError(f"control labels must be distinct and not 'causal': {labels[1:]}")
  notes = {c[0]: c[2] for c in controls if len(c) > 2 and c[2]}
  run, excluded = [], {}
  for label, w, *_ in controls:
    if w is None:
      excluded[label] = notes.pop(label, "not run")
    elif inert_weights(w):
      excluded[label] = ZERO_WEIGHTS
    else:
      run.append((label, np.asarray(w, np.float32)))
  weights = [np.asarray(W, np.float32)] + [w for _, w in run]
  if any(w.shape != weights[0].shape for w in weights):
    raise ValueError(f"every control weighting must have W's shape {weights[0].shape}")
  lams, taus, owner = _arms(sweep, len(weights))
  W_arms = np.stack(
    [weights[g] for g in owner]
  )  # arm 0 (lambda = 0) is the identity whatever its W
  extra = {k: v for k, v in (("excluded", excluded), ("notes", notes)) if v}
  return ["causal"] + [label for label, _ in run], run, extra, W_arms, lams, taus


def sweep_with_controls(
  rollout,
  spec: EnvSpec,
  policy_params,
  W,
  sweep: SweepConfig,
  controls: Sequence[tuple[str, np.ndarray]] | None = None,
  state_model=None,
  progress_fn=None,
  arm_chunk: int | None = None,
  cache=None,
) -> dict[str, Any]:
  """The sweep of W and of every control weighting in one compiled call per seed set (validation, held-out;
  `arm_chunk`, `cache`: `rollout.run_arms`').
  `controls`: (label, W') pairs, or (label, W', note) as `data_controls` gives; default
  `control_weights(W)`. A W' that is None or all zero is left out (see the module docstring).

  Returns {"causal": the causal weighting's `select_and_report` result (the plain sweep's, same
  arms and episodes), "controls": {label: the same for that control, less its per-step curves},
  "causal_vs_control": {label: stats.compare(control's reported arm, causal reported arm) on
  held-out episodes}, "verdict", "control_weights" (of the controls that ran), "timing"}, and where
  they apply "excluded" ({label: why it was left out}) and "notes" ({label: how it was drawn}).
  """
  labels, run, extra, W_arms, lams, taus = _weighting_arms(W, controls, sweep)
  val, test, timing = run_validation_and_heldout(
    rollout, policy_params, W_arms, None, lams, taus, sweep, progress_fn, arm_chunk, cache
  )
  out = choose_and_report(
    val, test, spec, sweep, rollout, labels, state_model, extra.get("excluded")
  )
  if "notes" in extra:
    out["notes"] = extra["notes"]
  out["control_weights"] = {label: w.tolist() for label, w in run}
  out["timing"] = {**timing, "arms": len(lams)}
  return out


def sweep_snapshots_with_controls(
  rollout,
  spec: EnvSpec,
  policy_params: Sequence[Any],
  policy_labels: Sequence[str],
  W,
  sweep: SweepConfig,
  controls: Sequence[tuple[str, np.ndarray]] | None = None,
  state_model=None,
  progress_fn=None,
) -> dict[str, Any]:
  """`sweep_with_controls` for several policies of one network (`sweep.sweep_snapshots`): every
  policy's causal and control arms in one compiled call per seed set. Each policy and each weighting
  chooses its own setting on validation seeds; the controls are the same W' for every policy.

  Returns {"snapshots": [{"label", **the causal weighting's `select_and_report` result, "controls":
  {"controls", "causal_vs_control", "verdict", "control_weights"} as `as_sweep_result` gives}],
  "timing", "policy_mode"}: `sweep.sweep_snapshots`' shape, with each snapshot's controls.
  """
  labels, run, extra, W_arms, lams, taus = _weighting_arms(W, controls, sweep)
  val, test, timing = run_snapshots(
    rollout, policy_params, policy_labels, W_arms, None, lams, taus, sweep, progress_fn
  )
  weights = {label: w.tolist() for label, w in run}
  per = []
  for p, label in enumerate(policy_labels):
    res = choose_and_report(
      take_leading(val, p),
      take_leading(test, p),
      spec,
      sweep,
      rollout,
      labels,
      state_model,
      extra.get("excluded"),
    )
    if "notes" in extra:
      res["notes"] = extra["notes"]
    per.append({"label": label, **_causal_with_controls(res, weights)})
  return {
    "policy_mode": getattr(rollout, "policy_mode", "deterministic"),
    "snapshots": per,
    "timing": {**timing, "arms": len(lams)},
  }


def _causal_with_controls(result: dict[str, Any], control_weights) -> dict[str, Any]:
  """The causal weighting's result of `choose_and_report`, with the controls under "controls"."""
  keys = ("controls", "causal_vs_control", "verdict", "excluded", "notes")
  extra = {k: result[k] for k in keys if k in result}
  return {**result["causal"], "controls": {**extra, "control_weights": control_weights}}


def as_sweep_result(result: dict[str, Any]) -> dict[str, Any]:
  """`sweep_with_controls`'s result shaped as a plain sweep's (the causal weighting's), with the
  controls under "controls", so every reader of sweep results reads it."""
  return {**_causal_with_controls(result, result["control_weights"]), "timing": result["timing"]}
