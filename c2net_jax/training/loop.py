"""Resumable PPO and SAC training loops, assembled from Brax's public building blocks.

Brax's `ppo.train` / `sac.train` keep their loop state (optimiser state, env state, PRNG key, replay
buffer) in local variables, and their restore path reloads only the network params, so a killed run
cannot continue where it stopped. The loops here mirror their math and key splitting (Brax 0.14.2:
`ppo/train.py`, `sac/train.py`, `acting.Evaluator`) with the same keyword arguments and defaults
(`PPOConfig`, `SACConfig`), but hold the whole loop state in one pytree, `LoopState`, which a
checkpoint saves and `load_checkpoint` restores bit for bit.

Devices: Brax `pmap`s over local devices with per-device keys and `pmean`ed gradients. Here every
function is `jit`ted: for the default device (the same computation as Brax's on one device), or,
given a mesh, the same global program partitioned by XLA over its devices (envs and minibatches
split, gradients averaged by the cross-device mean of the loss), so any device count trains the same
run up to the order of floating-point reductions, and a checkpoint resumes on any count. Not supported (a ValueError names
them): vision, domain randomisation, adaptive-KL learning-rate schedules, resets between evals,
distributional critics and training-metric logging.

The parts, each importable on its own:
  options     the loop's options (`PPOConfig`, `SACConfig`, `make_config`, `check_options`)
  program     `LoopState`, `Program` and the pieces PPO and SAC share
  ppo         `make_ppo`
  sac         `make_sac`
  checkpoint  checkpoints (`save_checkpoint`, `load_checkpoint`, `load_portable`,
              `resume_steps`)
This module runs a `Program`: `make_program`, `run` (host-side: evaluations, callbacks) and
`evaluate`; it re-exports the parts' public names.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import jax
import numpy as np

from c2net_jax.training.checkpoint import (
  LOOP_META,
  LOOP_STATE,
  LOOP_STATES_KEPT,
  PORTABLE_STATE,
  clear_partial,
  load_checkpoint,
  load_portable,
  portable_steps,
  resumable_steps,
  resume_steps,
  save_checkpoint,
)
from c2net_jax.training.options import (
  CONFIGS,
  PPOConfig,
  SACConfig,
  check_options,
  make_config,
  options,
)
from c2net_jax.training.program import LoopState, Metrics, Program, portable, stack_seeds
from c2net_jax.training.ppo import make_ppo
from c2net_jax.training.sac import make_sac

__all__ = [
  "CONFIGS",
  "LOOP_META",
  "LOOP_STATE",
  "LOOP_STATES_KEPT",
  "LoopState",
  "PORTABLE_STATE",
  "Metrics",
  "PPOConfig",
  "Program",
  "SACConfig",
  "check_options",
  "clear_partial",
  "env_steps",
  "epoch_estimate",
  "evaluate",
  "evaluates",
  "iteration",
  "load_checkpoint",
  "load_portable",
  "make_config",
  "make_ppo",
  "make_program",
  "make_sac",
  "options",
  "portable",
  "portable_steps",
  "resumable_steps",
  "resume_steps",
  "run",
  "save_checkpoint",
  "skip_evaluation",
  "stack_seeds",
]


def make_program(environment: Any, algo: str, kwargs: dict[str, Any], mesh: Any = None) -> Program:
  """The `Program` for `algo` ("ppo" or "sac") with Brax-style keyword arguments; with a `mesh`
  (`c2net_jax.mesh`), data-parallel over its devices."""
  config = make_config(algo, kwargs)
  return (make_ppo if algo == "ppo" else make_sac)(environment, config, mesh)


def _stacked(state: LoopState) -> bool:
  """Whether `state` stacks several seeds on a leading axis (`loop_program.stack_seeds`)."""
  return np.ndim(state.iteration) > 0


def _eval_keys(state: LoopState) -> tuple[jax.Array, jax.Array]:
  """(the evaluator's next key, this evaluation's unroll key), as `Evaluator.run_evaluation` splits;
  per seed for a state of stacked seeds."""
  if _stacked(state):
    keys = jax.vmap(jax.random.split)(state.eval_key)
    return keys[:, 0], keys[:, 1]
  eval_key, unroll_key = jax.random.split(state.eval_key)
  return eval_key, unroll_key


def evaluate(
  program: Program, state: LoopState, training_metrics: Metrics
) -> tuple[LoopState, Metrics, float]:
  """One evaluation as Brax's `Evaluator.run_evaluation` does it; returns (state, metrics, seconds).
  For stacked seeds every episode metric holds one value per seed."""
  eval_key, unroll_key = _eval_keys(state)
  t = time.perf_counter()
  em = program.eval_unroll(program.policy_params(state.training_state), unroll_key)
  em = jax.tree.map(np.asarray, jax.block_until_ready(em))
  seconds = time.perf_counter() - t
  lengths = np.maximum(em.episode_steps, 1.0).astype(float)
  metrics: Metrics = {}
  for fn, suffix in ((np.mean, ""), (np.std, "_std")):  # over the episodes (the last axis)
    for name, value in em.episode_metrics.items():
      metrics[f"eval/episode_{name}{suffix}"] = fn(
        value / lengths if name.endswith("per_step") else value, axis=-1
      )
  metrics["eval/avg_episode_length"] = np.mean(em.episode_steps, axis=-1)
  metrics["eval/std_episode_length"] = np.std(em.episode_steps, axis=-1)
  metrics["eval/epoch_eval_time"] = seconds
  metrics["eval/sps"] = program.config.episode_length * program.config.num_eval_envs / seconds
  return state.replace(eval_key=eval_key), {**training_metrics, **metrics}, seconds


def skip_evaluation(state: LoopState) -> LoopState:
  """The state after an evaluation that is not run: the evaluator's key advances as `evaluate`
  advances it, so later evaluations, checkpoints and the final state do not depend on which
  evaluations ran (and training never reads the evaluator's key)."""
  return state.replace(eval_key=_eval_keys(state)[0])


def env_steps(state: LoopState) -> int:
  """Env steps trained so far (of each seed, for stacked seeds: they step alike)."""
  steps = state.training_state.env_steps
  if _stacked(state):
    steps = jax.tree.map(lambda x: x[0], steps)
  return int(steps)


def iteration(state: LoopState) -> int:
  """Training epochs done (of each seed, for stacked seeds)."""
  return int(np.asarray(state.iteration).reshape(-1)[0])


def evaluates(iteration: int, num_iterations: int, eval_every: int) -> bool:
  """Whether `run` evaluates after epoch `iteration` (1-based): every `eval_every`-th and the last."""
  return iteration % eval_every == 0 or iteration == num_iterations


def run(
  program: Program,
  state: LoopState | None = None,
  *,
  clock: dict[str, float] | None = None,
  on_eval: Callable[[int, Metrics], None] = lambda step, metrics: None,
  on_checkpoint: Callable[[int, LoopState, dict[str, float]], None] = lambda step, state, clock: (
    None
  ),
  checkpoint_every: int = 1,
  eval_every: int = 1,
  stop_after: int | None = None,
  time_limit_s: float | None = None,
) -> LoopState:
  """Runs the loop from `state` (None: a fresh start with the initial evaluation) to the end.

  After every epoch: evaluate when `evaluates(...)` says so (else `skip_evaluation`), then
  `on_eval(step, metrics)` with the training metrics and the evaluation's, if any, then (every
  `checkpoint_every`-th epoch and the last) `on_checkpoint(step, state, clock)`, where `clock`
  holds the host-side wall-time counters to save with it and pass back as `clock` on resume.
  `stop_after` returns after that many epochs of this call (a test's simulated kill);
  `time_limit_s` returns before an epoch that would end more than that many seconds after this call
  began, by `epoch_estimate` (the first epoch of a fresh run always runs). Host-side only; the loop
  state depends on neither, nor on `eval_every`.
  With stacked seeds (`loop_program.stack_seeds`) the state and every metric but the timings hold
  one entry per seed.
  """
  if isinstance(eval_every, bool) or not isinstance(eval_every, int) or eval_every < 1:
    raise ValueError(f"eval_every must be an integer >= 1, got {eval_every!r}")
  t_call, resumed = time.perf_counter(), state is not None
  clock = dict(clock or {"training_walltime": 0.0, "eval_walltime": 0.0})
  prior = (
    (clock["training_walltime"] + clock["eval_walltime"]) / max(iteration(state), 1)
    if (state is not None)
    else 0.0
  )
  took: list[float] = []  # this call's epochs, each with its evaluation
  if state is None:
    state = program.init()
    if program.config.num_evals > 1:
      state, metrics, seconds = evaluate(program, state, {})
      clock["eval_walltime"] += seconds
      on_eval(0, {"eval/walltime": clock["eval_walltime"], **metrics})
    state = jax.block_until_ready(program.start(state))
  done = 0
  while iteration(state) < program.num_iterations and (stop_after is None or done < stop_after):
    t = time.perf_counter()
    ahead = epoch_estimate(took, prior)
    if time_limit_s is not None and (done or resumed) and t - t_call + ahead > time_limit_s:
      break
    state, loss_metrics = program.epoch(state)
    stacked = _stacked(state)
    loss_metrics = jax.tree.map(  # one value per seed for stacked seeds
      lambda x: np.asarray(x, np.float64) if stacked else float(np.mean(x)),
      jax.block_until_ready(loss_metrics),
    )
    seconds = time.perf_counter() - t
    clock["training_walltime"] += seconds
    metrics = {
      "training/sps": program.env_steps_per_epoch / seconds,
      "training/walltime": clock["training_walltime"],
      **{f"training/{k}": v for k, v in loss_metrics.items()},
    }
    step, it = env_steps(state), iteration(state)
    if evaluates(it, program.num_iterations, eval_every):
      state, metrics, eval_seconds = evaluate(program, state, metrics)
      clock["eval_walltime"] += eval_seconds
    else:
      state = skip_evaluation(state)
    on_eval(step, {"eval/walltime": clock["eval_walltime"], **metrics})
    if it % checkpoint_every == 0 or it == program.num_iterations:
      on_checkpoint(step, state, dict(clock))
    done += 1
    took.append(time.perf_counter() - t)
  return state


def epoch_estimate(took: list[float], prior: float) -> float:
  """Seconds the next epoch (with its evaluation) is expected to take, for `run`'s time limit:
  the longest of this call's epochs after its first, once there is one; before that the longer of
  its first and `prior` (the mean epoch a resumed run's clock records; 0 for a fresh run). The first
  epoch of a call compiles the epoch program, which on a GPU can take longer than several epochs
  (hopper `paper`: about 45 s of compile against 22 s per epoch), so it only counts until an epoch
  without compilation is timed."""
  if len(took) > 1:
    return max(took[1:])
  return max([prior, *took])
