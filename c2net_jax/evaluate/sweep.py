"""The lambda x tau sweep: every arm in one compiled call, a setting chosen on validation seeds and
reported on held-out seeds, for one policy or several (`sweep_snapshots`), and the paired statistics
of an arm against the uncorrected one (`summarize`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.evaluate import stats
from c2net_jax import storage
from c2net_jax.evaluate.rollout import run_arms
from c2net_jax.ncm.evaluation import LinearSCM
from envs.spec import EnvSpec


def summarize(
  results: dict[str, np.ndarray],
  spec: EnvSpec,
  baseline_arm: int,
  treated_arm: int,
  windows: Sequence[int],
  state_model: LinearSCM | None = None,
) -> dict[str, Any]:
  """Statistics of arm `treated_arm` against `baseline_arm` (same initial states)."""
  ret = results["returns"]
  base_total, treat_total = ret[baseline_arm].sum(-1), ret[treated_arm].sum(-1)
  out: dict[str, Any] = {"return": stats.compare(base_total, treat_total)}
  out["components"] = {
    name: stats.compare(ret[baseline_arm][:, k], ret[treated_arm][:, k])
    for k, name in enumerate(spec.reward_names)
  }
  out["windows"] = {
    str(w): stats.compare(
      results["window_returns"][baseline_arm][:, i], results["window_returns"][treated_arm][:, i]
    )
    for i, w in enumerate(windows)
  }
  fell_b, fell_t = results["fell"][baseline_arm], results["fell"][treated_arm]
  out["fall_rate"] = {"baseline": float(fell_b.mean()), "treated": float(fell_t.mean())}
  out["episode_length"] = {
    "baseline": float(results["length"][baseline_arm].mean()),
    "treated": float(results["length"][treated_arm].mean()),
  }
  out["actions"] = {
    "mean_gain": dict(
      zip(spec.action_names, np.mean(results["mean_gain"][treated_arm], 0).tolist())
    ),
    "mean_abs_raw": dict(
      zip(spec.action_names, np.mean(results["mean_abs_raw"][treated_arm], 0).tolist())
    ),
    "mean_abs_corrected": dict(
      zip(spec.action_names, np.mean(results["mean_abs_action"][treated_arm], 0).tolist())
    ),
  }
  out["policy_entropy_change"] = float(np.mean(results["entropy_change"][treated_arm]))
  if state_model is not None and "state_model_sq_error" in results:
    sq = results["state_model_sq_error"]
    out["state_prediction"] = {
      "baseline": state_model.nrmse(sq[baseline_arm]),
      "treated": state_model.nrmse(sq[treated_arm]),
      "edges": state_model.edges,
    }
  return out


@dataclasses.dataclass(frozen=True)
class SweepConfig:
  """The lambda x tau grid, and the seeds that choose a setting versus those that report it."""

  lams: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0)
  taus: tuple[float, ...] = (0.1, 0.5, 1.0, 5.0)
  validation_seed: int = 1000
  heldout_seed: int = 2000
  min_validation_gain_p: float = (
    0.05  # a setting is chosen only if it beats lambda=0 at this p (paired)
  )

  def __post_init__(self):
    if not self.lams or not self.taus:
      raise ValueError("sweep needs at least one lambda and one tau")
    if any(not 0.0 < lam <= 1.0 for lam in self.lams):
      raise ValueError(
        "sweep lambdas must be in (0, 1] (lambda = 0 is always included as the baseline)"
      )
    if any(t <= 0 for t in self.taus):
      raise ValueError("sweep taus must be > 0")
    for name, values in (("lambdas", self.lams), ("taus", self.taus)):
      twice = sorted({float(v) for v in values if list(map(float, values)).count(float(v)) > 1})
      if twice:
        raise ValueError(
          f"sweep {name} {','.join(f'{v:g}' for v in values)} name {twice[0]:g} twice; give each "
          "once (one arm per setting)"
        )
    if self.validation_seed == self.heldout_seed:
      raise ValueError("validation and held-out seeds must differ")

  def arms(self) -> tuple[list[float], list[float]]:
    """Arm 0 is the uncorrected policy (lambda = 0); the rest is the grid."""
    lams, taus = [0.0], [1.0]
    for lam in self.lams:
      for tau in self.taus:
        lams.append(float(lam))
        taus.append(float(tau))
    return lams, taus


def run_validation_and_heldout(
  rollout,
  policy_params,
  W,
  ncm_params,
  lams,
  taus,
  sweep: SweepConfig,
  progress_fn=None,
  arm_chunk: int | None = None,
  cache: Path | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, dict[str, float]]]:
  """Every arm on the validation seeds, then on the held-out seeds: one executable, only the key
  differs. Returns (validation results, held-out results, {"validation": timing, "heldout": timing});
  `progress_fn(event, info)` hears "validation_done" and "heldout_done", info holding the seed set's
  name for people ("seeds": "validation" / "held-out"), the arm count and the run's timing.
  `arm_chunk`, `cache`: `run_arms`' (each seed set's groups under `cache/<validation|heldout>`)."""
  runs, timing = {}, {}
  seed_sets = (
    ("validation", "validation", sweep.validation_seed),
    ("heldout", "held-out", sweep.heldout_seed),
  )
  for name, label, seed in seed_sets:
    runs[name], timing[name] = run_arms(
      rollout,
      policy_params,
      W,
      ncm_params,
      lams,
      taus,
      jax.random.PRNGKey(seed),
      arm_chunk,
      None if cache is None else Path(cache) / name,
    )
    if progress_fn:
      progress_fn(f"{name}_done", {"seeds": label, "arms": len(lams), **timing[name]})
  return runs["validation"], runs["heldout"], timing


def sweep_and_select(
  rollout,
  spec: EnvSpec,
  policy_params,
  W,
  ncm_params,
  sweep: SweepConfig,
  state_model: LinearSCM | None = None,
  progress_fn=None,
  arm_chunk: int | None = None,
  cache: Path | None = None,
) -> dict[str, Any]:
  """Chooses (lambda, tau) on validation seeds and reports it on held-out seeds (`arm_chunk`,
  `cache`: `run_arms`').

  Both runs evaluate the whole grid in one compiled call (`run_validation_and_heldout`). The chosen
  arm is the best validation mean *if* it beats lambda = 0 with paired p < `min_validation_gain_p`;
  otherwise lambda = 0 is chosen and the report says correction did not help. The headline
  statistics come from the held-out run only.
  """
  lams, taus = sweep.arms()
  val, test, timing = run_validation_and_heldout(
    rollout, policy_params, W, ncm_params, lams, taus, sweep, progress_fn, arm_chunk, cache
  )
  return {**select_and_report(val, test, spec, sweep, rollout, state_model), "timing": timing}


def select_and_report(
  val: dict[str, np.ndarray],
  test: dict[str, np.ndarray],
  spec: EnvSpec,
  sweep: SweepConfig,
  rollout,
  state_model: LinearSCM | None,
) -> dict[str, Any]:
  """`sweep_and_select`'s choice on the validation results and its report on the held-out ones (host arrays [K, ...])."""
  lams, taus = sweep.arms()
  val_total = val["returns"].sum(-1)  # [K, E]
  grid = []
  for k in range(len(lams)):
    cmp = stats.compare(val_total[0], val_total[k]) if k else None
    grid.append(
      {
        "lam": lams[k],
        "tau": taus[k],
        "val_mean": float(val_total[k].mean()),
        "val_paired_p": cmp["paired_p"] if cmp else None,
        "val_pct_change": cmp["pct_change"] if cmp else 0.0,
      }
    )
  best = int(np.argmax(val_total.mean(-1)))
  helps = (
    best != 0
    and grid[best]["val_paired_p"] is not None
    and grid[best]["val_paired_p"] < sweep.min_validation_gain_p
  )
  chosen = best if helps else 0
  test_total = test["returns"].sum(-1)
  for k in range(len(lams)):
    grid[k]["heldout_mean"] = float(test_total[k].mean())
  windows = rollout.windows
  # When lambda = 0 is chosen, the held-out report compares the best corrected validation arm anyway,
  # so the reader sees what correction would have done, clearly marked as not chosen.
  best_corrected = 1 + int(np.argmax(val_total[1:].mean(-1)))
  reported = chosen if chosen else best_corrected
  return {
    "policy_mode": getattr(rollout, "policy_mode", "deterministic"),
    "chosen": {
      "lam": lams[chosen],
      "tau": taus[chosen],
      "arm": chosen,
      "correction_helps_on_validation": bool(helps),
    },
    "best_validation": {"lam": lams[best], "tau": taus[best], "arm": best},
    "heldout": summarize(test, spec, 0, reported, windows, state_model),
    "heldout_arm": {"lam": lams[reported], "tau": taus[reported], "is_chosen": reported == chosen},
    "grid": grid,
    "curves": {
      key: test[key][[0, reported]].tolist()
      for key in ("curve_reward_mean", "curve_reward_std", "curve_alive", "curve_forward")
    },
    "fall_steps": {
      "baseline": test["length"][0][test["fell"][0]].tolist(),
      "treated": test["length"][reported][test["fell"][reported]].tolist(),
    },
  }


def over_policies(rollout):
  """The paired rollout vmapped over a leading axis of the policy parameters: f(stacked_params [P, ...],
  W, ncm_params, lams, taus, key) -> every result with a leading [P] axis, in one compiled call.

  Every policy runs from the same reset keys and per-step keys, as the arms of one policy do (the
  correction, the NCM and the grid are shared; the P policies must share one network).
  """
  vmapped = jax.jit(jax.vmap(rollout, in_axes=(0, None, None, None, None, None)))
  for attr in ("windows", "num_steps", "policy_mode"):
    setattr(vmapped, attr, getattr(rollout, attr))
  vmapped.arm_axis = 1  # results [P, K, ...]: `run_arms` groups arms on this axis
  return vmapped


def stack_policies(policy_params: Sequence[Any], labels: Sequence[str]) -> Any:
  """The parameters of several policies (e.g. snapshots of one run) stacked along a new leading axis."""
  if not policy_params or len(policy_params) != len(labels):
    raise ValueError(
      f"need one label per policy, got {len(policy_params)} policies and {len(labels)} labels"
    )

  def layout(params):
    return jax.tree.structure(params), [np.shape(x) for x in jax.tree.leaves(params)]

  first = layout(policy_params[0])
  for label, params in zip(labels, policy_params):
    if layout(params) != first:
      raise ValueError(
        f"policy {label!r} has other parameters than {labels[0]!r} (a different network): "
        "only policies of one architecture can be swept together"
      )
  return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *policy_params)


def take_leading(results: dict[str, np.ndarray], p) -> dict[str, np.ndarray]:
  """`results` indexed on their leading axis: policy `p` of a run over stacked policies
  (`over_policies`), or a list of arms."""
  return {k: v[p] for k, v in results.items()}


def run_snapshots(
  rollout, policy_params, labels, W, ncm_params, lams, taus, sweep: SweepConfig, progress_fn=None
):
  """`run_validation_and_heldout` for several policies of one network, stacked and vmapped
  (`stack_policies`, `over_policies`): every result gets a leading [P] axis (`take_leading`)."""
  return run_validation_and_heldout(
    over_policies(rollout),
    stack_policies(policy_params, labels),
    W,
    ncm_params,
    lams,
    taus,
    sweep,
    progress_fn,
  )


def sweep_snapshots(
  rollout,
  spec: EnvSpec,
  policy_params: Sequence[Any],
  labels: Sequence[str],
  W,
  ncm_params,
  sweep: SweepConfig,
  state_model: LinearSCM | None = None,
  progress_fn=None,
) -> dict[str, Any]:
  """`sweep_and_select` for several policies of one network (a run's under-converged snapshots) at once.

  The validation run and the held-out run each evaluate every policy's whole lambda x tau grid in one
  compiled call (`run_snapshots`), so P snapshots cost one compile, not P. Each policy's (lambda, tau)
  is chosen on its own validation results and reported on its own held-out results, exactly as
  `sweep_and_select` would for that policy alone (the same keys: the same episodes).
  Returns {"snapshots": [{"label", **sweep_and_select's result without timing}], "timing", "policy_mode"}.
  """
  lams, taus = sweep.arms()
  val, test, timing = run_snapshots(
    rollout, policy_params, labels, W, ncm_params, lams, taus, sweep, progress_fn
  )
  per = [
    {
      "label": label,
      **select_and_report(
        take_leading(val, p), take_leading(test, p), spec, sweep, rollout, state_model
      ),
    }
    for p, label in enumerate(labels)
  ]
  return {
    "policy_mode": getattr(rollout, "policy_mode", "deterministic"),
    "snapshots": per,
    "timing": timing,
  }


def write_result(path, result: dict[str, Any]):
  """Writes a sweep's result (`sweep.json`) as compact JSON: indented, its per-episode arrays would
  take one line per number."""
  return storage.write_json(path, result, indent=None)
