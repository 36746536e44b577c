"""Exports: a finished `c2net train` run reduced to what evaluation needs (a compact baseline, small
enough to commit), an unfinished one as a portable training state, and a finished pipeline run's
corrected policy as one file.

`export_baseline(run_dir, out)` (`c2net export RUN_DIR --out DIR`) writes DIR with the run's layout,
so `policy.load_policy`, `c2net evaluate`, `c2net sweep` and `c2net pipeline --policy DIR` read it
as they read the run itself:
  config.json, spec.json, metrics.jsonl   copied from the run (the training curve is metrics.jsonl)
  run.json        the run's, with `checkpoint_steps` listing the checkpoints kept here
  checkpoints/    the final checkpoint and the run's snapshots (Brax params with the observation
                  normaliser; no optimiser state, env state or replay buffer; of PPO's params only
                  the normaliser and the policy, as Brax's inference function reads them: the value
                  network, half a PPO checkpoint, only trains)
  baseline.json   what the policy is and how good it is: env, algo, preset, seed, steps, wall time,
                  `final_return` (deterministic, >= 64 full episodes: the run's own or measured
                  here), `reference_return` (a short measurement that `check_reference` repeats
                  to show the committed policy still gives its recorded number), for hopper and
                  walker2d `gymnasium_return` (the same policy in Gymnasium's own env, >= 100
                  episodes; `c2net_jax.evaluate.gym`) and package versions
It is built in a temporary sibling directory and renamed into place; an existing DIR is refused.

`export_state(run_dir, out)` (`c2net export RUN_DIR --out DIR --state`) does the same for an
unfinished PPO run: DIR is a run directory that `c2net train --resume DIR` continues, with the
params of every checkpoint (compact, as above) and, in the newest, the portable training state
(`checkpoint`: params, optimiser state, normaliser, step counters and PRNG keys; the env states
are drawn anew at resume). Megabytes where the full state of thousands of MJX envs is tens, so an
unfinished run can travel between machines and be committed.

`export_corrected(run, out)` (`c2net export RUN --corrected --out DIR`) writes a finished pipeline
run's corrected policy (its chosen (lambda, tau), or one given) as `OUT/corrected_policy.npz`: the
base policy's inference params (Brax's normalizer and policy params, as leaves), its network
(`policy.BraxPolicyConfig`), W, the correction and the env's spec, with `OUT/corrected.json`, the
same description for people. No pickle: the file loads with `allow_pickle=False`, through
`policy.load_policy` (every command's `--policy` takes it) or `policy.load_corrected`. Mode "state"
(weights that follow the state through the NCM) is not exported.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from c2net_jax.evaluate import gym as gym_eval
from c2net_jax import identity, storage
from c2net_jax.evaluate import correct as correct_lib
from c2net_jax.evaluate.correct import CorrectionConfig
from c2net_jax.training import policy as policy_lib
from envs.spec import EnvSpec

BASELINE = "baseline.json"
COPIED = ("config.json", "spec.json", "metrics.jsonl")
# A checkpoint's files that are not params: the training loop's state and orbax's commit marker
# (which names the absolute path it was written to).
NOT_PARAMS = ("loop_state.npz", "loop_state.json", "commit_success.txt")


def _returns(run_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
  from c2net_jax.evaluate.rollout import run_returns

  out = run_returns(run_dir, episodes, seed=seed)
  out.pop("timing")
  return out


def compact_checkpoint(src: str | Path, dst: str | Path, algo: str) -> Path:
  """Copies the Brax checkpoint `src` to `dst` with only what acting needs (see the module docstring).

  A PPO checkpoint keeps its first two params (normaliser, policy) and drops the value network; the
  policy's arrays are unchanged bit for bit. Other checkpoints are copied as they are, without the
  training loop's state.
  """
  # orbax saves and restores absolute paths only
  src, dst = Path(src).resolve(), Path(dst).resolve()
  if algo != "ppo":
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(*NOT_PARAMS))
    return dst
  from flax.training import orbax_utils
  from orbax import checkpoint as ocp

  from c2net_jax.training.policy import load_params

  params = load_params(src)[:2]
  ocp.PyTreeCheckpointer().save(dst, params, save_args=orbax_utils.save_args_from_target(params))
  for name in NOT_PARAMS:
    (dst / name).unlink(missing_ok=True)
  for config in src.glob("*_network_config.json"):
    shutil.copyfile(config, dst / config.name)
  return dst


def export_baseline(
  run_dir: str | Path,
  out: str | Path,
  *,
  final_episodes: int = 64,
  reference_episodes: int = 16,
  reference_seed: int = 0,
  gymnasium_episodes: int = 100,
) -> Path:
  """Writes the compact baseline of the finished run `run_dir` into `out` (see the module docstring)."""
  run_dir, out = Path(run_dir), Path(out)
  if not (run_dir / "run.json").is_file():
    raise FileNotFoundError(f"{run_dir} is not a finished c2net train run (no run.json)")
  if out.exists():
    raise FileExistsError(f"{out} already exists; choose another --out")
  if final_episodes < 2 or reference_episodes < 2:
    raise ValueError("final_episodes and reference_episodes must be >= 2")
  run = storage.read_json(run_dir / "run.json")
  keep = sorted(
    {int(run["final_step"])} | {int(s) for s in run["snapshots"].values() if s is not None}
  )
  tmp = out.parent / f".tmp-{out.name}-{os.getpid()}"
  shutil.rmtree(tmp, ignore_errors=True)
  (tmp / "checkpoints").mkdir(parents=True)
  try:
    for name in COPIED:
      shutil.copyfile(run_dir / name, tmp / name)
    for step in keep:
      name = f"{step:012d}"
      compact_checkpoint(run_dir / "checkpoints" / name, tmp / "checkpoints" / name, run["algo"])
    storage.write_json(
      tmp / "run.json", {**run, "checkpoint_steps": keep, "exported_from": str(run_dir)}
    )
    final = run.get("final_return")
    if (
      not final
      or final.get("episodes", 0) < final_episodes
      or final.get("policy_mode") != "deterministic"
    ):
      final = _returns(tmp, final_episodes, reference_seed)
    reference = _returns(tmp, reference_episodes, reference_seed)
    gym_return = None
    if run["env"] in gym_eval.GYMNASIUM_ENVS and gymnasium_episodes:
      try:
        gym_return = gym_eval.gymnasium_returns(tmp, gymnasium_episodes, seed=reference_seed)
      except ImportError as e:  # a plain install: the baseline is still written, without this score
        gym_return = {"skipped": str(e)}
    config = storage.read_json(tmp / "config.json")
    storage.write_json(
      tmp / BASELINE,
      {
        "env": run["env"],
        "algo": run["algo"],
        "preset": run["preset"],
        "seed": run["seed"],
        "final_step": run["final_step"],
        "snapshots": run["snapshots"],
        "num_timesteps": config["brax_kwargs"]["num_timesteps"],
        "train_wall_s": run.get("wall_s"),
        "train_device": run.get("device"),
        "final_training_eval_return": run.get("final_eval_return"),
        "final_return": {k: v for k, v in final.items() if k != "timing"},
        "reference_return": reference,
        "gymnasium_return": gym_return,
        "packages": storage.package_versions(),
      },
    )
    os.replace(tmp, out)
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  return out


def export_state(run_dir: str | Path, out: str | Path) -> Path:
  """Writes the portable state of the unfinished run `run_dir` into `out` (see the module
  docstring); returns `out`. The newest checkpoint with a portable state is the one kept to resume
  from; checkpoints written after it (params only) are left out, as a resume would redo them."""
  from c2net_jax.training import checkpoint as loop_checkpoint, policy

  run_dir, out = Path(run_dir), Path(out)
  if (run_dir / "run.json").is_file():
    raise FileExistsError(
      f"{run_dir} is a finished run; export it as a compact baseline (without --state)"
    )
  for name in ("config.json", "spec.json"):
    if not (run_dir / name).is_file():
      raise FileNotFoundError(f"{run_dir} is not a c2net train run (no {name})")
  if out.exists():
    raise FileExistsError(f"{out} already exists; choose another --out")
  storage.check_unlocked(run_dir, "training run")
  algo = storage.read_json(run_dir / "config.json")["train"]["algo"]
  ckpt = run_dir / "checkpoints"
  loop_checkpoint.clear_partial(ckpt)
  steps = loop_checkpoint.portable_steps(ckpt)
  if not steps:
    why = (
      "a SAC run resumes only from its full loop state (the replay buffer does not travel)"
      if algo == "sac"
      else "no checkpoint holds a portable state"
    )
    raise FileNotFoundError(f"{run_dir}: nothing to export with --state: {why}")
  newest = steps[-1]
  tmp = out.parent / f".tmp-{out.name}-{os.getpid()}"
  shutil.rmtree(tmp, ignore_errors=True)
  (tmp / "checkpoints").mkdir(parents=True)
  try:
    for name in COPIED:
      if (run_dir / name).is_file():
        shutil.copyfile(run_dir / name, tmp / name)
    for step in [s for s in policy.checkpoint_steps(run_dir) if s <= newest]:
      name = f"{step:012d}"
      compact_checkpoint(ckpt / name, tmp / "checkpoints" / name, algo)
    for name in (loop_checkpoint.PORTABLE_STATE, loop_checkpoint.LOOP_META):
      shutil.copyfile(ckpt / f"{newest:012d}" / name, tmp / "checkpoints" / f"{newest:012d}" / name)
    os.replace(tmp, out)
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  return out


def read_baseline(path: str | Path) -> dict[str, Any]:
  """A compact baseline's `baseline.json`; a clear error when `path` is not one."""
  path = Path(path)
  if not (path / BASELINE).is_file():
    raise FileNotFoundError(
      f"{path} is not a compact baseline (no {BASELINE}); make one with `c2net export`"
    )
  return storage.read_json(path / BASELINE)


def check_reference(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
  """(recorded, measured again): the baseline's reference return, measured with the same episodes and seed."""
  recorded = read_baseline(path)["reference_return"]
  return recorded, _returns(Path(path), recorded["episodes"], recorded["seed"])


# --- a corrected policy as one file -----------------------------------------------------------

CORRECTED_DESCRIPTION = "corrected.json"  # the corrected policy file's description, for people


def save_corrected(
  path: str | Path,
  params: Any,
  network,
  W: Any,
  correction: CorrectionConfig,
  spec: EnvSpec,
  policy_mode: str = "deterministic",
  extra: dict[str, Any] | None = None,
) -> Path:
  """Writes a corrected policy as one .npz (see the module docstring): `params` are a Brax PPO/SAC
  policy's (normalizer, policy[, ...]) params, of which the first two (all inference needs) are
  kept; `network` its `policy.BraxPolicyConfig`."""
  normalizer, policy = jax.device_get(params[0]), jax.device_get(params[1])
  meta = {
    "format": policy_lib.CORRECTED_FORMAT,
    "policy": {"network": network.to_dict(), "policy_mode": policy_mode},
    "correction": dataclasses.asdict(correction),
    "spec": spec.to_dict(),
    **identity.of_spec(spec),
    "packages": storage.package_versions(),
    **(extra or {}),
  }
  arrays = {"W": np.asarray(W, np.float32)}
  for name, tree in (("normalizer", normalizer), ("policy", policy)):
    for i, leaf in enumerate(jax.tree.leaves(tree)):
      arrays[f"{name}/{i}"] = np.asarray(leaf)
  arrays["meta"] = np.asarray(json.dumps(storage.jsonable(meta)))
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  import io

  buf = io.BytesIO()
  np.savez(buf, **arrays)
  storage.atomic_write_bytes(path, buf.getvalue())
  return path


def export_corrected(
  run_dir: str | Path, out: str | Path, lam: float | None = None, tau: float | None = None
) -> Path:
  """Writes the corrected policy of a finished pipeline run (mode "precomputed") into `out`:
  `corrected_policy.npz` and `corrected.json` (see the module docstring). (lam, tau): the run's
  chosen setting (summary.json `chosen`) unless both are given. Returns the .npz's path."""
  import envs
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.run_dir import RunDir

  if (lam is None) != (tau is None):
    raise ValueError("give both --lambda and --tau, or neither (the run's chosen setting)")
  out = Path(out)
  if out.exists() and (not out.is_dir() or any(out.iterdir())):
    raise FileExistsError(f"--out {out} already exists; choose a new directory")
  run = RunDir(run_dir)
  summary = run.summary()
  ev = summary["config"]["eval"]
  if ev["mode"] != "precomputed":
    raise ValueError(
      f"{run_dir} corrects in mode {ev['mode']!r}; a corrected policy is exported for mode "
      "precomputed (one W) only"
    )
  chosen = summary["chosen"]
  lam, tau = (chosen["lam"], chosen["tau"]) if lam is None else (lam, tau)
  correction = correct_lib.correction_config(ev, lam, tau)
  spec = envs.spec(summary["config"]["env"])
  fitted = FittedNCM.load(run.ncm())
  identity.check(str(run.ncm()), fitted.identity, f"the run {run.root}", identity.of_spec(spec))
  policy_path = run.policy()
  policy_mode = summary.get("policy_mode", "deterministic")
  _, params, _ = policy_lib.load_policy(policy_path, expect_spec=spec, policy_mode=policy_mode)
  network = policy_lib.policy_network_config(policy_path)
  arm = summary.get("heldout_arm", {})
  same_arm = (float(arm.get("lam", -1)), float(arm.get("tau", -1))) == (
    correction.lam,
    correction.tau,
  )
  extra = {
    "source": {
      "run": str(run_dir),
      "policy": str(policy_path),
      "stage_keys": summary.get("stage_keys"),
      "chosen": chosen,
      "setting": "chosen"
      if (correction.lam, correction.tau) == (chosen["lam"], chosen["tau"])
      else "given",
      **({"heldout_return": summary["heldout"]["return"]} if same_arm else {}),
    }
  }
  path = save_corrected(
    out / policy_lib.CORRECTED_ARTIFACT,
    params,
    network,
    fitted.precomputed_weights,
    correction,
    spec,
    policy_mode,
    extra,
  )
  meta = policy_lib.read_meta(path)
  meta.pop("packages", None)
  storage.write_json(
    out / CORRECTED_DESCRIPTION, {**meta, "W": np.asarray(fitted.precomputed_weights)}
  )
  return path
