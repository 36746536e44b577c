"""Compact baselines: a finished `c2net train` run reduced to what evaluation needs, small enough to commit.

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
                  episodes; `c2net_jax.gym_eval`) and package versions
It is built in a temporary sibling directory and renamed into place; an existing DIR is refused.

`export_state(run_dir, out)` (`c2net export RUN_DIR --out DIR --state`) does the same for an
unfinished PPO run: DIR is a run directory that `c2net train --resume DIR` continues, with the
params of every checkpoint (compact, as above) and, in the newest, the portable training state
(`loop_checkpoint`: params, optimiser state, normaliser, step counters and PRNG keys; the env states
are drawn anew at resume). Megabytes where the full state of thousands of MJX envs is tens, so an
unfinished run can travel between machines and be committed.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from c2net_jax import gym_eval, storage

BASELINE = "baseline.json"
COPIED = ("config.json", "spec.json", "metrics.jsonl")
# A checkpoint's files that are not params: the training loop's state and orbax's commit marker
# (which names the absolute path it was written to).
NOT_PARAMS = ("loop_state.npz", "loop_state.json", "commit_success.txt")


def _returns(run_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
  from c2net_jax.evaluate import run_returns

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
