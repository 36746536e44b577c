"""A sweep and its output directory: sweep.json, the figures and summary.md.

One path for every sweep. `run_sweep` chooses (lambda, tau) on validation seeds and reports it on
held-out seeds, with or without placebo controls; the pipeline's sweep stage calls it, and so does
`sweep`, which loads a policy and an NCM, runs it (over several snapshots of the policy, when asked)
and writes the directory `c2net sweep` leaves. `resweep` sweeps a finished pipeline run again with
its own policy, NCM, eval settings, seed and grid: its under-converged snapshots, another weighting
of W, or its placebo controls.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from c2net_jax import distributed, identity, storage
from c2net_jax.evaluate import controls as controls_lib
from c2net_jax.evaluate.rollout import EvalConfig, rollout_for
from c2net_jax.evaluate.sweep import SweepConfig, sweep_and_select, sweep_snapshots, write_result
from c2net_jax.report import figures, markdown

ProgressFn = Callable[[str, dict[str, Any]], None]


def print_progress(event: str, info: dict[str, Any]) -> None:
  """One line on stderr as each seed set of a sweep ends (a large CPU sweep runs for hours)."""
  print(
    f"[sweep] {info['seeds']} seeds done: {info['arms']} arms, compile {info['compile_s']:.1f} s, "
    f"run {info['run_s']:.1f} s ({info['env_steps_per_s']:,.0f} env steps/s)",
    file=sys.stderr,
    flush=True,
  )


def load_models(
  policy: str | Path,
  ncm: str | Path,
  step: str | None = None,
  policy_mode: str = "deterministic",
  head: Path | None = None,
  mode: str = "state",
  network: str | None = None,
):
  """(env, policy_fn, policy params, NCM, the source of mode state's W(s): the head or the NCM).

  The env is the policy's, with the env options it was trained with; the NCM and the head must
  belong to it (`identity.check`, then the variable names). `network`: a Brax-saved policy's
  `--policy-network`."""
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.ncm.head import WeightHead
  from c2net_jax.training.policy import load_policy, run_env

  if head is not None and mode != "state":
    raise ValueError(f"--head applies to mode state only (mode is {mode!r})")
  policy_fn, params, spec = load_policy(policy, step, policy_mode=policy_mode, network=network)
  env = run_env(policy, network)
  spec = env.spec
  fitted = FittedNCM.load(ncm)
  env_id = identity.of_spec(spec)
  identity.check(f"--ncm {ncm}", fitted.identity, f"--policy {policy}", env_id)
  if tuple(fitted.graph.action_names) != tuple(spec.action_names):
    raise ValueError(f"NCM {ncm} was fitted on other actions than the policy's env {spec.name}")
  source = fitted
  if head is not None:
    source = WeightHead.load(head)
    identity.check(f"--head {head}", source.identity, f"--policy {policy}", env_id)
    names = (
      source.meta.get("action_names", list(spec.action_names)),
      source.meta.get("reward_names", list(spec.reward_names)),
    )
    if (source.n_action, source.n_reward, len(source.s_mean)) != (
      spec.action_size,
      spec.num_rewards,
      spec.obs_size,
    ) or names != (list(spec.action_names), list(spec.reward_names)):
      raise ValueError(f"weight head {head} does not fit {spec.name}'s states, actions and rewards")
  return env, policy_fn, params, fitted, source


def state_model(fitted, data: Path | None, env, policy: str | Path):
  """The linear SCM of the NCM's significant edges fitted on the transitions at `data` (None
  without), which must be the policy's env's (`identity.check`) over the NCM's variables."""
  if data is None:
    return None
  from c2net_jax.data import Transitions
  from c2net_jax.ncm.evaluation import significant_scm

  transitions = Transitions.load(data)
  identity.check(
    f"--data {data}", transitions.identity, f"--policy {policy}", identity.of_spec(env.spec)
  )
  return significant_scm(fitted, transitions)


def control_weightings(
  fitted, seed: int, data=None, progress_fn=None, keep: Path | None = None
) -> list[tuple]:
  """The placebo weightings of the NCM's W (`controls.control_weights`) and, given the transitions
  `data`, the regression and random-graph controls fitted on them (`controls.data_controls`).

  `keep`: a JSON file the weightings are written to, and read from when it exists, so a sweep
  resumed without its transitions runs the same controls as the attempt that drew them."""
  if keep is not None and Path(keep).is_file():
    return [
      (label, None if w is None else np.asarray(w, np.float32), *rest)
      for label, w, *rest in storage.read_json(keep)
    ]
  weightings = controls_lib.control_weights(fitted.precomputed_weights, seed=seed)
  if data is not None:
    weightings += controls_lib.data_controls(fitted, data, seed=seed, progress_fn=progress_fn)
  if keep is not None:
    storage.write_json(keep, [[label, w, *rest] for label, w, *rest in weightings])
  return weightings


def run_sweep(
  rollout,
  spec,
  policy_params,
  fitted,
  sweep_config: SweepConfig,
  ncm_params=None,
  weightings: Sequence[tuple] | None = None,
  state_model=None,
  progress_fn: ProgressFn | None = None,
  arm_chunk: int | None = None,
  cache: Path | None = None,
) -> dict[str, Any]:
  """The sweep of the NCM's W over `sweep_config`'s grid, chosen on validation seeds and reported on
  held-out seeds (`sweep.sweep_and_select`); with `weightings`, every control weighting beside it
  in the same call, the result shaped as a plain sweep's with the controls under "controls"
  (`controls.as_sweep_result`). `ncm_params`: mode state's W(s) source's params. `arm_chunk`,
  `cache`: `rollout.run_arms`'."""
  W = fitted.precomputed_weights
  if weightings is not None:
    return controls_lib.as_sweep_result(
      controls_lib.sweep_with_controls(
        rollout,
        spec,
        policy_params,
        W,
        sweep_config,
        weightings,
        state_model=state_model,
        progress_fn=progress_fn,
        arm_chunk=arm_chunk,
        cache=cache,
      )
    )
  return sweep_and_select(
    rollout,
    spec,
    policy_params,
    W,
    ncm_params,
    sweep_config,
    state_model=state_model,
    progress_fn=progress_fn,
    arm_chunk=arm_chunk,
    cache=cache,
  )


def arm_cache(out: Path, arrays: Any, settings: dict[str, Any]) -> Path:
  """OUT/arms/<key>: where a sweep run in arm groups keeps each finished group (`run_arms`' cache),
  keyed by the SHA-256 of everything its episodes depend on (the bytes of `arrays`' leaves: policy
  params, W, the NCM's; the JSON of `settings`), so a rerun of the same sweep resumes where it
  stopped and any other one starts afresh; groups of other keys are removed."""
  h = hashlib.sha256(json.dumps(storage.jsonable(settings), sort_keys=True).encode())
  for leaf in jax.tree.leaves(arrays):
    a = np.asarray(leaf)
    h.update(f"{a.dtype}{a.shape}".encode())
    h.update(np.ascontiguousarray(a).tobytes())
  root, key = Path(out) / "arms", h.hexdigest()[:12]
  if root.is_dir():
    for old in root.iterdir():
      if old.name != key:
        shutil.rmtree(old) if old.is_dir() else old.unlink()
  (root / key).mkdir(parents=True, exist_ok=True)
  return root / key


def _step_of(label: str) -> str | None:
  return None if label == "latest" else label


def _run_snapshots(
  policy,
  labels: Sequence[str],
  first_params,
  env,
  policy_mode: str,
  rollout,
  fitted,
  ncm_params,
  sweep_config: SweepConfig,
  scm,
  weightings,
  progress_fn,
) -> dict[str, Any]:
  """Every snapshot's grid in one compiled call (`sweep.sweep_snapshots`), and every control
  weighting's with it when `weightings` is given (`controls.sweep_snapshots_with_controls`)."""
  from c2net_jax.training.policy import load_policy, resolve_step

  steps = [resolve_step(policy, _step_of(label)) for label in labels]
  if len(set(steps)) != len(steps):
    raise ValueError(
      f"--snapshots {','.join(labels)} name the same checkpoint twice (steps {steps})"
    )
  params = [first_params] + [
    load_policy(policy, _step_of(label), expect_spec=env.spec, policy_mode=policy_mode)[1]
    for label in labels[1:]
  ]
  W = fitted.precomputed_weights
  if weightings is None:
    result = sweep_snapshots(
      rollout,
      env.spec,
      params,
      labels,
      W,
      ncm_params,
      sweep_config,
      state_model=scm,
      progress_fn=progress_fn,
    )
  else:
    result = controls_lib.sweep_snapshots_with_controls(
      rollout,
      env.spec,
      params,
      labels,
      W,
      sweep_config,
      weightings,
      scm,
      progress_fn=progress_fn,
    )
  for snap, step in zip(result["snapshots"], steps):
    snap["step"] = step
  return result


def write(out: Path, result: dict[str, Any], spec, num_steps: int, **recorded: Any) -> Path | None:
  """OUT/sweep.json (the result with its number of steps, `recorded` and the env's identity), the
  figures and OUT/summary.md, as `c2net sweep` leaves them; returns summary.md's path, or None,
  writing nothing, on a process of a multi-process run other than the writer."""
  result["num_steps"] = num_steps
  if not distributed.is_writer():
    return None
  write_result(out / "sweep.json", {**result, **recorded, **identity.of_spec(spec)})
  if "snapshots" in result:
    figures.plot_bars(
      [{"label": s["label"], "return": s["heldout"]["return"]} for s in result["snapshots"]],
      out / "raw_vs_corrected.png",
    )
    for s in result["snapshots"]:
      figures.plot_heatmap(s["grid"], out / f"lambda_tau_heatmap_{s['label']}.png")
    text = markdown.snapshot_sweep_markdown(f"C2-Net sweep over snapshots of {spec.name}", result)
  else:
    figures.plot_heatmap(result["grid"], out / "lambda_tau_heatmap.png")
    figures.plot_reward_curves(result, out / "reward_curves.png")
    figures.plot_fall_hist(result, out / "fall_times.png", num_steps)
    text = markdown.sweep_markdown(f"C2-Net sweep on {spec.name}", result)
  return storage.write_text(out / "summary.md", text)


def sweep(
  out: Path,
  policy: str | Path,
  ncm: str | Path,
  eval_config: EvalConfig,
  sweep_config: SweepConfig,
  step: str | None = None,
  snapshots: Sequence[str] | None = None,
  head: Path | None = None,
  data: Path | None = None,
  controls: bool = False,
  network: str | None = None,
  mesh=None,
  env_chunk: int | None = None,
  progress_fn: ProgressFn | None = None,
  arm_chunk: int | None = None,
) -> Path | None:
  """`c2net sweep`: the lambda x tau grid of `policy` corrected with `ncm`'s W, written into `out`
  (`write`). `snapshots`: several checkpoints of the run (steps, fractions or "latest"), each chosen
  on its own validation seeds, instead of `step`. `controls`: placebo weightings beside W (mode
  precomputed; with `data`, also the regression and random-graph controls). `data`: transitions
  that the linear SCM of the NCM's significant edges is fitted on, to score each arm's state
  prediction. `arm_chunk`: the arms run in groups of this many, each kept under OUT/arms/
  (`arm_cache`) as it finishes, so the same sweep run again after a kill resumes at its first
  unfinished group; removed once the result is written. Returns summary.md's path (None on a
  process that does not write)."""
  mode, policy_mode = eval_config.mode, eval_config.policy_mode
  if controls and mode != "precomputed":
    raise ValueError("--controls runs with --mode precomputed")
  if arm_chunk is not None and snapshots:
    raise ValueError("--arm-chunk sweeps one policy; --snapshots runs every snapshot in one call")
  first = _step_of(snapshots[0]) if snapshots else step
  env, policy_fn, params, fitted, source = load_models(
    policy, ncm, first, policy_mode, head, mode, network
  )
  scm = state_model(fitted, data, env, policy)
  rollout = rollout_for(
    env, policy_fn, env.spec, eval_config, source, scm, mesh=mesh, env_chunk=env_chunk
  )
  ncm_params = source.params if mode == "state" else None
  cache = None
  if arm_chunk is not None:
    settings = {"eval": eval_config, "sweep": sweep_config, "controls": controls}
    settings["data"] = None if data is None else storage.file_digest(data)
    cache = arm_cache(out, (params, fitted.precomputed_weights, ncm_params), settings)
  weightings = None
  if controls:
    from c2net_jax.data import Transitions

    transitions = Transitions.load(data) if data is not None else None
    keep = None if cache is None else cache / "weightings.json"  # a resumed sweep's same controls
    weightings = control_weightings(fitted, eval_config.seed, transitions, keep=keep)
  if snapshots:
    result = _run_snapshots(
      policy,
      snapshots,
      params,
      env,
      policy_mode,
      rollout,
      fitted,
      ncm_params,
      sweep_config,
      scm,
      weightings,
      progress_fn,
    )
  else:
    result = run_sweep(
      rollout,
      env.spec,
      params,
      fitted,
      sweep_config,
      ncm_params,
      weightings,
      scm,
      progress_fn,
      arm_chunk=arm_chunk,
      cache=cache,
    )
  recorded = {"config": eval_config, "sweep_config": sweep_config, "head": head}
  written = write(out, result, env.spec, rollout.num_steps, **recorded)
  if cache is not None and distributed.is_writer():
    shutil.rmtree(cache.parent)
  return written


def resweep(
  run: str | Path,
  out: str | Path,
  snapshots: Sequence[str] | None = None,
  weighting: str | None = None,
  controls: bool = False,
  num_envs: int | None = None,
  progress_fn: ProgressFn | None = None,
  arm_chunk: int | None = None,
) -> Path | None:
  """Sweeps finished pipeline run `run` again into `out` as its sweep stage did: its policy, NCM,
  eval settings, seed and grid, with the causal model's state prediction when the run kept its
  transitions. `snapshots`: the policy's under-converged snapshots (else its final policy);
  `weighting`: another weighting of W than the run's; `controls`: placebo controls beside it;
  `num_envs`: other paired episodes per arm than the run's; `arm_chunk`: `sweep`'s (resumable arm
  groups under OUT/arms/). Mode precomputed runs only."""
  from c2net_jax.run_dir import RunDir

  rd = RunDir(run)
  summary = rd.summary()
  ev, grid = summary["config"]["eval"], summary["config"]["sweep"]
  if ev["mode"] != "precomputed":
    raise ValueError(
      f"{run} was swept in mode {ev['mode']!r}; a re-sweep takes precomputed runs only"
    )
  eval_config = EvalConfig(
    num_envs=num_envs or ev["num_envs"],
    num_steps=ev["num_steps"] or storage.read_json(rd.sweep())["num_steps"],
    mode=ev["mode"],
    reward=ev["reward"],
    weighting=weighting or ev["weighting"],
    seed=ev["seed"],
    policy_mode=ev["policy_mode"],
  )
  data = rd.transitions()
  return sweep(
    Path(out),
    rd.policy(),
    rd.ncm(),
    eval_config,
    SweepConfig(lams=tuple(grid["lams"]), taus=tuple(grid["taus"])),
    snapshots=snapshots,
    data=data if data.exists() else None,
    controls=controls,
    progress_fn=progress_fn,
    arm_chunk=arm_chunk,
  )
