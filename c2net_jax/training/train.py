"""Stage `train`: baseline policies with Brax's PPO and SAC, trained by `c2net_jax.training.loop`, into a
run directory. What to train is a `TrainConfig` (`config`, presets in `presets`).

The loop mirrors Brax's `ppo.train` / `sac.train` (same arguments, math and key splitting; on one
device or split over several, `devices`) but checkpoints its whole state, so `resume(run_dir)` (`c2net train --resume DIR`) continues
a killed run to the same final params as an uninterrupted one.

A run directory holds:
  config.json     the resolved `TrainConfig` (preset + overrides) and the loop's keyword arguments
  spec.json       the env spec the policy was trained on (checked again at load time)
  checkpoints/    one per epoch (`{step:012d}/`, every `checkpoint_every`-th): Brax/orbax params
                  plus the loop state (see `checkpoint`); written to a temp dir and renamed
  metrics.jsonl   one line at step 0 and one per epoch (Brax's namespaced metric keys; `eval/` ones
                  where that epoch was evaluated, see `TrainConfig.eval_every`)
  tensorboard/    the same scalars as tensorboard events (when tensorboardX is installed)
  run.json        written last: final step, eval curve, snapshot steps, wall time, and the steps at
                  which a resumed run drew its env states anew (`env_states_drawn_at`)

A PPO run travels as a portable state (`baseline.export_state`, `c2net export RUN --state`: megabytes, where
its full loop state holds the state of every training env): `resume` continues it with the saved
params, optimiser state, normaliser, counters and keys, and each env starting a fresh episode. The
run directory's exact resume is unchanged where the full state is at hand.

Several seeds of one config can train side by side (`train_seeds`, `c2net train --seeds`): one
program vmapped over their stacked loop states, one ordinary run directory per seed; stopped, they
continue side by side (`resume_seeds`, `c2net train --resume DIR1 DIR2 ...`) or one by one.

Under-converged snapshots: `run.json` maps each fraction in `TrainConfig.snapshot_fractions` of the
budget to the checkpoint step nearest to it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

import envs
from c2net_jax.training import policy, loop as train_loop
from c2net_jax import storage
from c2net_jax.mesh import mesh_for
from c2net_jax.training.config import TrainConfig, check_seeds
from c2net_jax.training.presets import ALGOS, EVAL_EVERY, PRESETS
from envs.spec import EnvSpec

__all__ = [
  "ALGOS",
  "EVAL_EVERY",
  "PRESETS",
  "TrainProgressFn",
  "TrainConfig",
  "check_new_run_dir",
  "check_same_but_seed",
  "check_seeds",
  "resume",
  "resume_point",
  "resume_seeds",
  "train_baseline",
  "train_seeds",
]


@functools.lru_cache(maxsize=4)
def _program_cached(
  env: str, env_overrides: str, algo: str, kwargs: str, devices: int
) -> train_loop.Program:
  return train_loop.make_program(
    envs.make(env, **json.loads(env_overrides)), algo, json.loads(kwargs), mesh_for(devices)
  )


def _program(config: TrainConfig, kwargs: dict[str, Any], devices: int = 1) -> train_loop.Program:
  """The compiled loop for (env, kwargs), shared by runs in one process (e.g. a run and its resume)."""

  def dump(d):
    return json.dumps(storage.jsonable(d), sort_keys=True)

  return _program_cached(config.env, dump(config.env_overrides), config.algo, dump(kwargs), devices)


TrainProgressFn = Callable[[int, dict[str, float]], None]  # (env step, metrics)


def train_baseline(
  config: TrainConfig,
  out_dir: str | Path,
  progress_fn: TrainProgressFn | None = None,
  *,
  stop_after: int | None = None,
  time_limit_s: float | None = None,
  devices: int = 1,
) -> Path:
  """Trains a baseline and writes the run directory (see module docstring). Returns its path.

  `devices`: local devices the training is split over (`mesh.mesh_for`: 1 the one-device program,
  0 all); the envs, evaluation envs and minibatch must split evenly over them. Any count trains the
  same run up to the order of floating-point reductions; run.json records it.

  `stop_after`: return after that many training epochs (their checkpoints written, no run.json);
  `time_limit_s`: return before an epoch that would end after that many seconds
  (`train_loop.run`); `resume` continues such a run, as it does a killed one.
  """
  out = Path(out_dir)
  with storage.locked(out, "training run"):
    _check_contents(out)  # under the lock: no other process can start a run here meanwhile
    kwargs, program = _prepare(config, out, devices)
    return _train(config, kwargs, out, program, None, {}, progress_fn, stop_after, time_limit_s)


def _prepare(config: TrainConfig, out: Path, devices: int) -> tuple[dict[str, Any], Any]:
  """A fresh run directory's config.json and spec.json; returns (the loop's kwargs, its program)."""
  spec: EnvSpec = envs.spec(config.env, **config.env_overrides)
  kwargs = config.brax_kwargs()
  kwargs.setdefault("episode_length", spec.episode_length)
  program = _program(config, kwargs, devices)
  for stale in (
    "checkpoints",
    "tensorboard",
  ):  # a run killed before its first checkpoint: start over
    shutil.rmtree(out / stale, ignore_errors=True)
  (out / "metrics.jsonl").unlink(missing_ok=True)
  storage.write_json(out / "config.json", {"train": config, "brax_kwargs": kwargs})
  storage.write_json(out / "spec.json", spec.to_dict())
  return kwargs, program


def check_new_run_dir(out: str | Path) -> None:
  """Refuses a directory that another training is writing into (`storage.LockedError`) or that
  holds a finished or resumable run (FileExistsError naming what to do)."""
  out = Path(out)
  storage.check_unlocked(out, "training run")
  _check_contents(out)


def _check_contents(out: Path) -> None:
  if (out / "run.json").exists():
    raise FileExistsError(f"{out} already holds a finished run; choose another --out")
  resumable = train_loop.resume_steps(out / "checkpoints")
  if resumable:
    raise FileExistsError(
      f"{out} holds an unfinished run (checkpoint at step {resumable[-1]}); continue it with "
      f"`c2net train --resume {out}` or choose another --out"
    )
  if policy.checkpoint_steps(out):
    raise FileExistsError(
      f"{out} holds checkpoints that are not a resumable c2net run (e.g. Brax's own); "
      "choose another --out (nothing was deleted)"
    )
  ours = {"config.json", "spec.json", "metrics.jsonl", "tensorboard", "checkpoints"}
  if out.is_dir() and (
    others := sorted(
      p.name for p in out.iterdir() if p.name not in ours and not storage.is_temporary(p.name)
    )
  ):
    raise FileExistsError(
      f"{out} holds files this command did not write ({', '.join(others[:5])}); choose another --out"
    )


def resume(
  run_dir: str | Path,
  progress_fn: TrainProgressFn | None = None,
  *,
  stop_after: int | None = None,
  time_limit_s: float | None = None,
  devices: int = 1,
) -> Path:
  """Continues an unfinished run from its latest complete checkpoint; ends as `train_baseline` does.

  From a full loop state it reaches the same params as an uninterrupted run (the checkpoint holds
  the optimiser state, env state, normaliser, PRNG keys and, for SAC, the replay buffer). From a
  portable state (`baseline.export_state`) the env states are drawn anew (`loop_checkpoint.load_portable`)
  and run.json's `env_states_drawn_at` lists the step. `devices` as in `train_baseline`: a run may
  continue on another device count. `stop_after`, `time_limit_s` as in `train_baseline`.
  """
  run_dir = Path(run_dir)
  resume_point(run_dir)
  with storage.locked(run_dir, "training run"):
    return _resume(run_dir, progress_fn, stop_after, time_limit_s, devices)


def _resume(run_dir: Path, progress_fn, stop_after, time_limit_s, devices) -> Path:
  config, kwargs, program, state, meta = _load_newest(run_dir, devices)
  return _train(
    config, kwargs, run_dir, program, state, meta, progress_fn, stop_after, time_limit_s
  )


def _saved_config(run_dir: Path) -> tuple[TrainConfig, dict[str, Any]]:
  saved = storage.read_json(run_dir / "config.json")
  return TrainConfig.from_dict(saved["train"]), saved["brax_kwargs"]


def _load_newest(run_dir: Path, devices: int):
  """(config, kwargs, program, loop state, meta) of the unfinished run `run_dir` at its newest
  intact checkpoint (`_newest_intact`); params-only checkpoints past it are removed (redone)."""
  resume_point(run_dir)
  config, kwargs = _saved_config(run_dir)
  policy.run_spec(
    run_dir, envs.spec(config.env, **config.env_overrides)
  )  # e.g. a run begun on another physics backend
  ckpt = run_dir / "checkpoints"
  train_loop.clear_partial(ckpt)
  program = _program(config, kwargs, devices)
  step, state, meta = _newest_intact(ckpt, program)
  for later in policy.checkpoint_steps(run_dir):
    if later > step:
      shutil.rmtree(ckpt / f"{later:012d}")
  return config, kwargs, program, state, meta


def check_same_but_seed(run_dirs: Sequence[str | Path]) -> list[int]:
  """The seeds of the unfinished runs `run_dirs` (`resume_point` checks each); a ValueError unless
  they are two or more runs of one config (`TrainConfig` and loop options) but the seed."""
  dirs = [Path(d) for d in run_dirs]
  for d in dirs:
    resume_point(d)
  saved = [_saved_config(d) for d in dirs]

  def but_seed(config: TrainConfig, kwargs: dict[str, Any]):
    return dataclasses.replace(config, seed=0), {**kwargs, "seed": 0}

  for d, other in zip(dirs[1:], saved[1:]):
    if but_seed(*other) != but_seed(*saved[0]):
      raise ValueError(
        f"{d} and {dirs[0]} are runs of different configs (not only another seed); resume them "
        "one by one"
      )
  seeds = [config.seed for config, _ in saved]
  if len(dirs) < 2 or len(set(seeds)) != len(seeds):
    raise ValueError(
      f"resuming side by side needs two or more runs of different seeds, got {seeds}"
    )
  return seeds


def resume_seeds(
  run_dirs: Sequence[str | Path],
  progress_fn: TrainProgressFn | None = None,
  *,
  stop_after: int | None = None,
  time_limit_s: float | None = None,
) -> list[Path]:
  """Continues the unfinished runs `run_dirs` of one config but the seed side by side, as
  `train_seeds` trains them: each seed's newest state (full loop state, else portable with its env
  states drawn anew, as `resume` loads it), stacked, trained on in one program, each run directory
  written as `resume` writes it. Each seed gets the params its own `resume` would give, up to float
  rounding. The runs must stand at one step (as `train_seeds` leaves them). On one device."""
  dirs = [Path(d) for d in run_dirs]
  seeds = check_same_but_seed(dirs)  # a directory given twice is a seed given twice: refused
  with contextlib.ExitStack() as stack:
    for d in dirs:
      stack.enter_context(storage.locked(d, "training run"))
    loaded = [_load_newest(d, 1) for d in dirs]
    steps = [train_loop.env_steps(state) for _, _, _, state, _ in loaded]
    if len(set(steps)) != 1:
      at = ", ".join(f"{d} at step {s:,}" for d, s in zip(dirs, steps))
      raise ValueError(
        f"runs resumed side by side must stand at one step ({at}); resume them alone"
      )
    programs = [program for _, _, program, _, _ in loaded]
    recs = [
      _Recorder(c, kwargs, d, program, steps[0], meta, progress_fn if i == 0 else None)
      for i, (d, (c, kwargs, program, _, meta)) in enumerate(zip(dirs, loaded))
    ]
    state = jax.tree.map(lambda *xs: jax.numpy.stack(xs), *[s for _, _, _, s, _ in loaded])
    config, meta = loaded[0][0], loaded[0][4]
    del loaded
    return _run_stacked(
      config, programs, state, meta.get("clock"), recs, seeds, stop_after, time_limit_s
    )


def _run_stacked(config, programs, state, clock, recs, seeds, stop_after, time_limit_s):
  """Runs the stacked program of `programs` from `state` (None: a fresh start), each seed's
  metrics and checkpoints to its `_Recorder`; each run's directory."""

  def on_eval(step: int, metrics: dict[str, Any]) -> None:
    for i, rec in enumerate(recs):
      rec.on_eval(step, {k: (v[i] if np.ndim(v) else v) for k, v in metrics.items()})

  def on_checkpoint(step: int, state: train_loop.LoopState, clock: dict[str, float]) -> None:
    for i, rec in enumerate(recs):
      rec.on_checkpoint(step, jax.tree.map(lambda x: x[i], state), clock)

  try:
    state = train_loop.run(
      train_loop.stack_seeds(programs),
      state,
      clock=clock,
      on_eval=on_eval,
      on_checkpoint=on_checkpoint,
      checkpoint_every=config.checkpoint_every,
      eval_every=config.eval_every,
      stop_after=stop_after,
      time_limit_s=time_limit_s,
    )
  finally:
    for rec in recs:
      rec.close()
  return [
    rec.finish(jax.tree.map(lambda x: x[i], state), seeds_trained_together=seeds)
    for i, rec in enumerate(recs)
  ]


def _newest_intact(ckpt: Path, program) -> tuple[int, Any, dict[str, Any]]:
  """(step, loop state, meta) of the newest checkpoint whose full loop state loads (an exact
  resume), else of the newest portable state that loads (env states drawn anew, recorded in meta's
  `env_states_drawn_at`); a damaged one is passed over with a note (it is redone)."""
  candidates = [
    *((s, train_loop.load_checkpoint) for s in reversed(train_loop.resumable_steps(ckpt))),
    *((s, train_loop.load_portable) for s in reversed(train_loop.portable_steps(ckpt))),
  ]
  for i, (step, load) in enumerate(candidates):
    try:
      state, meta = load(ckpt / f"{step:012d}", program)
    except ValueError as e:
      if i == len(candidates) - 1:
        raise
      nxt, nxt_load = candidates[i + 1]
      where = (
        "the checkpoint before it"
        if nxt_load is load
        else f"the portable state at step {nxt} (env states drawn anew)"
      )
      print(f"c2net: note: {e}; resuming from {where}", file=sys.stderr)
      continue
    if load is train_loop.load_portable:
      meta = {**meta, "env_states_drawn_at": [*meta.get("env_states_drawn_at", []), step]}
    return step, state, meta
  raise FileNotFoundError(f"{ckpt} holds no checkpoint to resume from")


def resume_point(run_dir: str | Path) -> int:
  """The step `resume(run_dir)` would continue from; a clear error when there is none."""
  run_dir = Path(run_dir)
  if not (run_dir / "config.json").exists() or not (run_dir / "spec.json").exists():
    raise FileNotFoundError(f"{run_dir} is not a c2net train run (no config.json/spec.json)")
  if (run_dir / "run.json").exists():
    raise FileExistsError(f"{run_dir} is a finished run (run.json exists); nothing to resume")
  steps = train_loop.resume_steps(run_dir / "checkpoints")
  if not steps:
    why = (
      "its checkpoints hold no loop state (written by Brax's own train)"
      if policy.checkpoint_steps(run_dir)
      else "it stopped before its first checkpoint"
    )
    raise FileNotFoundError(
      f"{run_dir} has no checkpoint to resume from: {why}; start it again with `c2net train`"
    )
  return steps[-1]


def _tensorboard(log_dir: Path, purge_step: int | None):
  """A tensorboardX writer, or None (with a note) when tensorboardX is not installed."""
  try:
    from tensorboardX import SummaryWriter
  except ImportError:
    print(
      "c2net: note: tensorboardX is not installed; no tensorboard scalars are written",
      file=sys.stderr,
    )
    return None
  return SummaryWriter(logdir=str(log_dir), purge_step=purge_step)


class _Recorder:
  """What a run directory records while its loop runs: metrics.jsonl, tensorboard scalars and
  checkpoints; then `finish` writes run.json. `resumed_at`: the env step a resumed run continues
  from (None for a fresh run)."""

  def __init__(self, config, kwargs, out: Path, program, resumed_at, meta, progress_fn):
    self.config, self.kwargs, self.out, self.program = config, kwargs, out, program
    self.curve: list[dict[str, Any]] = list(meta.get("curve", []))
    if resumed_at is not None:  # metrics logged after the resumed checkpoint are dropped and redone
      storage.write_text(out / "metrics.jsonl", "".join(json.dumps(r) + "\n" for r in self.curve))
    self.t_start = time.perf_counter() - meta.get("wall_s", 0.0)
    self.drawn_at: list[int] = list(meta.get("env_states_drawn_at", []))
    self.writer = _tensorboard(out / "tensorboard", None if resumed_at is None else resumed_at + 1)
    self.progress_fn = progress_fn

  def on_eval(self, step: int, metrics: dict[str, Any]) -> None:
    record = {
      "step": int(step),
      "wall_s": time.perf_counter() - self.t_start,
      **{k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0},
    }
    self.curve.append(record)
    storage.append_jsonl(self.out / "metrics.jsonl", record)
    if self.writer is not None:
      for k, v in record.items():
        if k != "step" and math.isfinite(v):
          self.writer.add_scalar(k, v, global_step=record["step"])
      self.writer.flush()
    if self.progress_fn:
      self.progress_fn(int(step), record)

  def on_checkpoint(self, step: int, state: train_loop.LoopState, clock: dict[str, float]) -> None:
    train_loop.save_checkpoint(
      self.out / "checkpoints",
      step,
      self.program,
      state,
      {
        "curve": self.curve,
        "wall_s": time.perf_counter() - self.t_start,
        "clock": clock,
        "env_states_drawn_at": self.drawn_at,
      },
    )

  def close(self) -> None:
    if self.writer is not None:
      self.writer.close()

  def finish(self, state: train_loop.LoopState, **extra: Any) -> Path:
    """run.json (with `extra`), unless the loop stopped early (`stop_after`: resumable)."""
    config, kwargs, out = self.config, self.kwargs, self.out
    if train_loop.iteration(state) < self.program.num_iterations:
      return out
    if train_loop.env_steps(state) < kwargs["num_timesteps"]:
      raise AssertionError(f"trained {train_loop.env_steps(state)} steps, fewer than num_timesteps")
    steps = policy.checkpoint_steps(out)
    total = kwargs["num_timesteps"]
    snapshots = {str(f): _nearest(steps, f * total) for f in config.snapshot_fractions}
    curve = self.curve
    evals = [(r["step"], r.get("eval/episode_reward")) for r in curve if "eval/episode_reward" in r]
    final_return = None
    if config.final_eval_episodes:  # the saved final policy, deterministic, full episodes
      from c2net_jax.evaluate.rollout import run_returns

      env = envs.make(config.env, **config.env_overrides)
      final_return = run_returns(
        out, config.final_eval_episodes, seed=config.seed, step=steps[-1], env=env
      )
    storage.write_json(
      out / "run.json",
      {
        "env": config.env,
        "algo": config.algo,
        "preset": config.preset,
        "seed": config.seed,
        "final_step": steps[-1] if steps else 0,
        "checkpoint_steps": steps,
        "snapshots": snapshots,
        "eval_curve": evals,
        "final_eval_return": evals[-1][1] if evals else None,
        "final_return": final_return,
        "wall_s": time.perf_counter() - self.t_start,
        "device": jax.devices()[0].device_kind,
        "devices": 1 if self.program.mesh is None else self.program.mesh.size,
        "env_states_drawn_at": self.drawn_at,
        **extra,
        "jax": jax.__version__,
        "packages": storage.package_versions(),
      },
    )
    return out


def _train(
  config: TrainConfig,
  kwargs: dict[str, Any],
  out: Path,
  program: train_loop.Program,
  state: train_loop.LoopState | None,
  meta: dict[str, Any],
  progress_fn: TrainProgressFn | None,
  stop_after: int | None,
  time_limit_s: float | None = None,
) -> Path:
  """Runs (or continues) the loop, writing metrics, tensorboard scalars, checkpoints and run.json."""
  resumed_at = None if state is None else train_loop.env_steps(state)
  rec = _Recorder(config, kwargs, out, program, resumed_at, meta, progress_fn)
  try:
    state = train_loop.run(
      program,
      state,
      clock=meta.get("clock"),
      on_eval=rec.on_eval,
      on_checkpoint=rec.on_checkpoint,
      checkpoint_every=config.checkpoint_every,
      eval_every=config.eval_every,
      stop_after=stop_after,
      time_limit_s=time_limit_s,
    )
  finally:
    rec.close()
  return rec.finish(state)


def train_seeds(
  config: TrainConfig,
  seeds: Sequence[int],
  out_dirs: Sequence[str | Path],
  progress_fn: TrainProgressFn | None = None,
  *,
  stop_after: int | None = None,
  time_limit_s: float | None = None,
) -> list[Path]:
  """Trains `config` for several seeds in one program (`train_loop.stack_seeds`: every seed's envs
  and networks in one vmapped epoch), one ordinary run directory per seed (`out_dirs`, in the order
  of `seeds`; config.json holds that seed). Each seed gets the params its own `train_baseline` would
  give, up to float rounding; a stopped one (`stop_after`, `time_limit_s`) continues alone with
  `resume(dir)`, or side by side with `resume_seeds`. run.json records the seeds trained together.
  `progress_fn` follows the first seed. On one device."""
  seeds, outs = [int(s) for s in seeds], [Path(o) for o in out_dirs]
  check_seeds(seeds)
  if len(outs) != len(seeds) or len(set(outs)) != len(outs):
    raise ValueError("train_seeds needs one run directory per seed, each its own")
  with contextlib.ExitStack() as stack:
    for out in outs:
      stack.enter_context(storage.locked(out, "training run"))
      _check_contents(out)
    configs = [dataclasses.replace(config, seed=s) for s in seeds]
    prepared = [_prepare(c, out, 1) for c, out in zip(configs, outs)]
    programs = [program for _, program in prepared]
    recs = [
      _Recorder(c, kwargs, out, program, None, {}, progress_fn if i == 0 else None)
      for i, (c, out, (kwargs, program)) in enumerate(zip(configs, outs, prepared))
    ]
    return _run_stacked(config, programs, None, None, recs, seeds, stop_after, time_limit_s)


def _nearest(steps: list[int], target: float) -> int | None:
  return min(steps, key=lambda s: abs(s - target)) if steps else None


def remove_partial_run(out: Path, before: set[str] | None) -> None:
  """After a run failed (disk full, I/O error) before its first checkpoint: removes what it wrote
  into `out` (`before`: the names there before it started; None: `out` did not exist), so no
  half-made run directory is left. A run with a checkpoint is kept to resume."""
  import shutil

  from c2net_jax.training.policy import checkpoint_steps

  if not out.is_dir() or checkpoint_steps(out):
    return
  for p in out.iterdir():
    if before is None or p.name not in before:
      shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
  if before is None:
    try:
      out.rmdir()
    except OSError:
      pass
