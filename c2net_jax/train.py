"""Stage `train`: baseline policies with Brax's PPO and SAC, trained by `c2net_jax.train_loop`.

The loop mirrors Brax's `ppo.train` / `sac.train` (same arguments, math and key splitting, single
device) but checkpoints its whole state, so `resume(run_dir)` (`c2net train --resume DIR`) continues
a killed run to the same final params as an uninterrupted one.

A run directory holds:
  config.json     the resolved `TrainConfig` (preset + overrides) and the loop's keyword arguments
  spec.json       the env spec the policy was trained on (checked again at load time)
  checkpoints/    one per evaluation (`{step:012d}/`, every `checkpoint_every`-th): Brax/orbax params
                  plus the loop state (see `train_loop`); written to a temp dir and renamed
  metrics.jsonl   one line per evaluation (Brax's namespaced metric keys)
  tensorboard/    the same scalars as tensorboard events (when tensorboardX is installed)
  run.json        written last: final step, eval curve, snapshot steps, wall time

Under-converged snapshots: evaluations are spaced so that checkpoints exist at the fractions in
`TrainConfig.snapshot_fractions` of the budget; `run.json` maps each fraction to its step.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

import c2net_jax  # noqa: F401  (installs the JAX compatibility shim before Brax trains)
import envs
from c2net_jax import policy, storage, train_loop
from envs.spec import EnvSpec

ALGOS = ("ppo", "sac")

# Hyperparameters. `paper` values follow the Brax training notebook's published settings where it
# has them (humanoid PPO; hopper and walker2d SAC); the other `paper` entries adapt those settings
# (noted per entry). `smoke` budgets are CPU-sized for tests and the quick start.
_PPO_BASE = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  unroll_length=10,
  num_minibatches=8,
  num_updates_per_batch=4,
  discounting=0.97,
  learning_rate=3e-4,
  entropy_cost=1e-2,
  num_envs=64,
  batch_size=64,
  reward_scaling=1.0,
  num_eval_envs=16,
)
_SAC_BASE = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  discounting=0.99,
  learning_rate=1e-3,
  num_envs=16,
  batch_size=128,
  grad_updates_per_step=1,
  min_replay_size=1024,
  max_replay_size=100_000,
  reward_scaling=1.0,
  num_eval_envs=16,
)

PRESETS: dict[tuple[str, str, str], dict[str, Any]] = {
  # causal_chain: 200-step episodes, no termination.
  ("causal_chain", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 100_000, "episode_length": 200},
  ("causal_chain", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 20_000, "episode_length": 200},
  # Hopper on CPU: ~1.2k env steps/s with 64 envs (ANCHORS), 200k steps reach ~400-500 return.
  ("hopper", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 200_000},
  ("hopper", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 30_000},
  ("walker2d", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 150_000},
  ("walker2d", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 20_000},
  ("humanoid", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 150_000, "discounting": 0.97},
  ("humanoid", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 20_000},
  # Brax notebook: humanoid PPO.
  ("humanoid", "ppo", "paper"): dict(
    num_timesteps=50_000_000,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    unroll_length=10,
    num_minibatches=32,
    num_updates_per_batch=8,
    discounting=0.97,
    learning_rate=3e-4,
    entropy_cost=1e-3,
    num_envs=2048,
    batch_size=1024,
    reward_scaling=0.1,
  ),
  # Brax notebook: hopper SAC and walker2d SAC.
  ("hopper", "sac", "paper"): dict(
    num_timesteps=6_553_600,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    discounting=0.997,
    learning_rate=6e-4,
    num_envs=128,
    batch_size=512,
    grad_updates_per_step=64,
    max_replay_size=1_048_576,
    min_replay_size=8192,
    reward_scaling=30.0,
  ),
  ("walker2d", "sac", "paper"): dict(
    num_timesteps=7_864_320,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    discounting=0.997,
    learning_rate=6e-4,
    num_envs=128,
    batch_size=128,
    grad_updates_per_step=32,
    max_replay_size=1_048_576,
    min_replay_size=8192,
    reward_scaling=5.0,
  ),
  # Adapted (ours): the notebook's ant/humanoid PPO settings with the hopper/walker budget, and the
  # notebook's hopper/walker2d SAC discount 0.997, which values staying up over the whole 1000-step
  # episode (with 0.97, an effective horizon of ~33 steps, hopper PPO learns to dive forward and fall).
  ("hopper", "ppo", "paper"): dict(
    num_timesteps=50_000_000,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    unroll_length=20,
    num_minibatches=32,
    num_updates_per_batch=4,
    discounting=0.997,
    learning_rate=3e-4,
    entropy_cost=1e-2,
    num_envs=4096,
    batch_size=512,
    reward_scaling=10.0,
  ),
  ("walker2d", "ppo", "paper"): dict(
    num_timesteps=50_000_000,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    unroll_length=20,
    num_minibatches=32,
    num_updates_per_batch=4,
    discounting=0.997,
    learning_rate=3e-4,
    entropy_cost=1e-2,
    num_envs=4096,
    batch_size=512,
    reward_scaling=10.0,
  ),
  ("humanoid", "sac", "paper"): dict(
    num_timesteps=10_000_000,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    discounting=0.99,
    learning_rate=6e-4,
    num_envs=256,
    batch_size=512,
    grad_updates_per_step=32,
    max_replay_size=1_048_576,
    min_replay_size=8192,
    reward_scaling=1.0,
  ),
}

# `sb3`: the budget and tuned MuJoCo hyperparameters of the paper's toolkit (Stable-Baselines3 with
# rl-baselines3-zoo), adapted to Brax's PPO/SAC. Source [Z]: rl-baselines3-zoo `hyperparams/sac.yml`
# ("Mujoco Envs": 1M steps, learning_starts 10000, Humanoid 2M; every other value SB3's SAC default:
# lr 3e-4, buffer 1M, batch 256, tau 0.005, gamma 0.99, one gradient step per env step, automatic
# entropy, two layers of 256) and `hyperparams/ppo.yml` (the tuned Hopper-v4 / Walker2d-v4 /
# Humanoid-v4 entries). Adaptations, because Brax's agents are not SB3's:
# - SAC: 8 parallel envs with 8 gradient steps per env step of all eight (the zoo's ratio of one
#   update per env step; SB3 steps one env). Brax fills `min_replay_size` with the initial policy's
#   actions, where SB3 samples `learning_starts` uniform random actions. No observation normalisation,
#   as SB3's SAC.
# - PPO: Brax updates on unrolls of many envs, not on one env's 512-step rollout: 32 envs x 16-step
#   unrolls make the zoo's 512-transition minibatch (batch_size 32 unrolls x 16 steps); the zoo's
#   gamma, GAE lambda, clip range, epochs (num_updates_per_batch), entropy and value coefficients,
#   gradient clip and two layers of 256 for both networks are kept (Brax's swish activation, where
#   the zoo uses ReLU; Brax's learned state-independent log std, initialised by Brax, where the zoo
#   starts at log std -2). PPO's budget is the one that reaches the quality bar on a CPU (see the
#   baselines' results), not the zoo's 1M.
# Training-time evaluations use 16 envs (stochastic, as Brax's); the committed baselines are scored
# afterwards on >= 64 deterministic episodes.
_SAC_SB3 = dict(
  num_timesteps=1_000_000,
  episode_length=1000,
  normalize_observations=False,
  action_repeat=1,
  discounting=0.99,
  learning_rate=3e-4,
  tau=0.005,
  num_envs=8,
  grad_updates_per_step=8,
  batch_size=256,
  min_replay_size=10_000,
  max_replay_size=1_000_000,
  reward_scaling=1.0,
  hidden_layer_sizes=(256, 256),
  num_eval_envs=16,
)
_PPO_SB3 = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  num_envs=32,
  unroll_length=16,
  batch_size=32,
  num_minibatches=16,
  reward_scaling=1.0,
  num_eval_envs=16,
  policy_hidden_layer_sizes=(256, 256),
  value_hidden_layer_sizes=(256, 256),
)
PRESETS.update(
  {
    ("hopper", "sac", "sb3"): _SAC_SB3,
    ("walker2d", "sac", "sb3"): _SAC_SB3,
    ("humanoid", "sac", "sb3"): {**_SAC_SB3, "num_timesteps": 2_000_000},
    # [Z] Hopper-v4: gamma 0.999, lr 9.80828e-05, ent_coef 0.00229519, clip 0.2, n_epochs 5,
    # gae_lambda 0.99, max_grad_norm 0.7, vf_coef 0.835671.
    ("hopper", "ppo", "sb3"): {
      **_PPO_SB3,
      "num_timesteps": 10_000_000,
      "discounting": 0.999,
      "learning_rate": 9.80828e-05,
      "entropy_cost": 0.00229519,
      "clipping_epsilon": 0.2,
      "num_updates_per_batch": 5,
      "gae_lambda": 0.99,
      "max_grad_norm": 0.7,
      "vf_loss_coefficient": 0.835671,
    },
    # [Z] Walker2d-v4: gamma 0.99, lr 5.05041e-05, ent_coef 0.000585045, clip 0.1, n_epochs 20,
    # gae_lambda 0.95, max_grad_norm 1, vf_coef 0.871923.
    ("walker2d", "ppo", "sb3"): {
      **_PPO_SB3,
      "num_timesteps": 10_000_000,
      "discounting": 0.99,
      "learning_rate": 5.05041e-05,
      "entropy_cost": 0.000585045,
      "clipping_epsilon": 0.1,
      "num_updates_per_batch": 20,
      "gae_lambda": 0.95,
      "max_grad_norm": 1.0,
      "vf_loss_coefficient": 0.871923,
    },
    # [Z] Humanoid-v4: gamma 0.95, lr 3.56987e-05, ent_coef 0.00238306, clip 0.3, n_epochs 5,
    # gae_lambda 0.9, max_grad_norm 2, vf_coef 0.431892; minibatch 256 transitions (batch_size 16 x 16).
    ("humanoid", "ppo", "sb3"): {
      **_PPO_SB3,
      "num_timesteps": 20_000_000,
      "discounting": 0.95,
      "learning_rate": 3.56987e-05,
      "entropy_cost": 0.00238306,
      "clipping_epsilon": 0.3,
      "num_updates_per_batch": 5,
      "gae_lambda": 0.9,
      "max_grad_norm": 2.0,
      "vf_loss_coefficient": 0.431892,
      "batch_size": 16,
      "num_minibatches": 32,
    },
  }
)

# AzureLoong PPO (forward, stepping, team); episode_length is the env's (default 1000 policy steps, 20 s
# at 50 Hz). Sources: [G] the Isaac Gym setup in loongOpen/Openloong-gymloong (AzureLoong config, as
# summarised in the shared SOURCE.md of the model); [P] MuJoCo Playground's Brax PPO configs for
# humanoid joysticks (`locomotion_params.brax_ppo_config`: G1/T1 and BerkeleyHumanoid JoystickFlatTerrain).
_AZURELOONG_PPO_PAPER = dict(
  num_timesteps=150_000_000,  # [P] BerkeleyHumanoid 150M (G1/T1 200M)
  num_envs=4096,  # [G]
  unroll_length=24,  # [G] 24 steps per env per update
  batch_size=128,
  num_minibatches=32,  # 128 x 32 = 4096 unrolls: one per env per update, as [G]; 32 minibatches [P]
  num_updates_per_batch=4,  # [P]
  discounting=0.98,
  gae_lambda=0.95,  # [G] gamma, lambda
  # [G] trains with lr 1e-5 under rsl_rl's adaptive-KL schedule, which moves the rate every update;
  # this loop has a fixed rate (adaptive schedules are refused), and [P] trains its humanoids with
  # Brax PPO at a fixed 3e-4, so we take [P]'s.
  learning_rate=3e-4,
  entropy_cost=5e-3,
  clipping_epsilon=0.2,
  max_grad_norm=1.0,  # [P] humanoid joysticks
  normalize_observations=True,
  reward_scaling=1.0,
  action_repeat=1,  # [P]; the env acts at 50 Hz itself
  policy_hidden_layer_sizes=(256, 256, 256),
  value_hidden_layer_sizes=(256, 256, 256),  # [G] 256x3 (ELU there,
  # Brax's swish here)
)
# CPU minutes (~1.1k env steps/s at 64 envs on a 2-core CPU, ~1 min of compiling per program): the
# paper preset at 64 envs (16 x 4 = one unroll per env per update) and 61k steps; 16 eval envs keep
# each evaluation to 16k env steps (~10 s). Measured on azureloong_forward, 3 evals, cold compilation
# cache: 3.6 min, eval return -49 -> 7.
_AZURELOONG_PPO_SMOKE = {
  **_AZURELOONG_PPO_PAPER,
  "num_timesteps": 61_440,
  "num_envs": 64,
  "batch_size": 16,
  "num_minibatches": 4,
  "num_eval_envs": 16,
}
for _env in ("azureloong_forward", "azureloong_stepping", "azureloong_team"):
  PRESETS[(_env, "ppo", "paper")] = _AZURELOONG_PPO_PAPER
  PRESETS[(_env, "ppo", "smoke")] = _AZURELOONG_PPO_SMOKE


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """What to train. `overrides` replace preset entries (Brax `ppo.train` / `sac.train` argument names).

  `checkpoint_every`: save a checkpoint every that many evaluations (and always at the last one);
  snapshots are picked among the saved steps. `final_eval_episodes`: once trained, the final
  policy's deterministic return over that many full episodes (`evaluate.policy_returns`, the
  sweep's uncorrected rollout) goes into run.json as `final_return`; 0 skips it. The evaluations
  during training are Brax's (stochastic policy, the preset's `num_eval_envs`).
  """

  env: str
  algo: str = "ppo"
  preset: str = "smoke"
  seed: int = 0
  num_evals: int = 11
  checkpoint_every: int = 1
  snapshot_fractions: tuple[float, ...] = (0.1, 0.25, 0.5)
  final_eval_episodes: int = 64
  overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
  env_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    if self.algo not in ALGOS:
      raise ValueError(f"unknown algo {self.algo!r}; known algos: {', '.join(ALGOS)}")
    if self.num_evals < 2:
      raise ValueError("num_evals must be >= 2 (one initial, one final evaluation)")
    if self.checkpoint_every < 1:
      raise ValueError("checkpoint_every must be >= 1")
    if self.final_eval_episodes != 0 and self.final_eval_episodes < 2:
      raise ValueError("final_eval_episodes must be 0 (none) or >= 2")

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
    """The inverse of `storage.write_json(..., config)` (as stored in a run's config.json)."""
    d = dict(d)
    d["snapshot_fractions"] = tuple(d.get("snapshot_fractions", cls.snapshot_fractions))
    return cls(**d)

  def brax_kwargs(self) -> dict[str, Any]:
    """The resolved keyword arguments of the training loop (Brax's names; see `train_loop`)."""
    base_env = "causal_chain" if self.env.startswith("causal_chain") else self.env
    key = (base_env, self.algo, self.preset)
    if key not in PRESETS:
      have = sorted(f"{a}/{p}" for (e, a, p) in PRESETS if e == base_env)
      raise ValueError(
        f"no {self.preset!r} preset for {self.env} with {self.algo}; "
        + (
          f"presets for {self.env}: {', '.join(have)}"
          if have
          else f"envs with presets: {', '.join(sorted({e for e, _, _ in PRESETS}))}"
        )
      )
    base = dict(PRESETS[key])
    train_loop.check_options(self.algo, self.overrides)
    base.update(self.overrides)
    base["seed"] = self.seed
    base["num_evals"] = self.num_evals
    return base


@functools.lru_cache(maxsize=4)
def _program_cached(env: str, env_overrides: str, algo: str, kwargs: str) -> train_loop.Program:
  return train_loop.make_program(
    envs.make(env, **json.loads(env_overrides)), algo, json.loads(kwargs)
  )


def _program(config: TrainConfig, kwargs: dict[str, Any]) -> train_loop.Program:
  """The compiled loop for (env, kwargs), shared by runs in one process (e.g. a run and its resume)."""

  def dump(d):
    return json.dumps(storage.jsonable(d), sort_keys=True)

  return _program_cached(config.env, dump(config.env_overrides), config.algo, dump(kwargs))


ProgressFn = Callable[[int, dict[str, float]], None]


def train_baseline(
  config: TrainConfig,
  out_dir: str | Path,
  progress_fn: ProgressFn | None = None,
  *,
  stop_after: int | None = None,
) -> Path:
  """Trains a baseline and writes the run directory (see module docstring). Returns its path.

  `stop_after`: return after that many training epochs (their checkpoints written, no run.json);
  `resume` continues such a run, as it does a killed one.
  """
  out = Path(out_dir)
  check_new_run_dir(out)
  spec: EnvSpec = envs.spec(config.env, **config.env_overrides)
  kwargs = config.brax_kwargs()
  kwargs.setdefault("episode_length", spec.episode_length)
  program = _program(config, kwargs)
  for stale in (
    "checkpoints",
    "tensorboard",
  ):  # a run killed before its first checkpoint: start over
    shutil.rmtree(out / stale, ignore_errors=True)
  (out / "metrics.jsonl").unlink(missing_ok=True)
  storage.write_json(out / "config.json", {"train": config, "brax_kwargs": kwargs})
  storage.write_json(out / "spec.json", spec.to_dict())
  return _train(config, kwargs, out, program, None, {}, progress_fn, stop_after)


def check_new_run_dir(out: str | Path) -> None:
  """Refuses a directory holding a finished or resumable run (FileExistsError naming what to do)."""
  out = Path(out)
  if (out / "run.json").exists():
    raise FileExistsError(f"{out} already holds a finished run; choose another --out")
  resumable = train_loop.resumable_steps(out / "checkpoints")
  if resumable:
    raise FileExistsError(
      f"{out} holds an unfinished run (checkpoint at step {resumable[-1]}); continue it with "
      f"`c2net train --resume {out}` or choose another --out"
    )


def resume(
  run_dir: str | Path, progress_fn: ProgressFn | None = None, *, stop_after: int | None = None
) -> Path:
  """Continues an unfinished run from its latest complete checkpoint; ends as `train_baseline` does.

  With the same seed it reaches the same params as an uninterrupted run (the checkpoint holds the
  optimiser state, env state, normaliser, PRNG keys and, for SAC, the replay buffer).
  """
  run_dir = Path(run_dir)
  step = resume_point(run_dir)
  saved = storage.read_json(run_dir / "config.json")
  config, kwargs = TrainConfig.from_dict(saved["train"]), saved["brax_kwargs"]
  policy.run_spec(
    run_dir, envs.spec(config.env, **config.env_overrides)
  )  # e.g. a run begun on another physics backend
  ckpt = run_dir / "checkpoints"
  train_loop.clear_partial(ckpt)
  program = _program(config, kwargs)
  state, meta = train_loop.load_checkpoint(ckpt / f"{step:012d}", program)
  for later in policy.checkpoint_steps(
    run_dir
  ):  # params-only checkpoints past the resumed one are redone
    if later > step:
      shutil.rmtree(ckpt / f"{later:012d}")
  return _train(config, kwargs, run_dir, program, state, meta, progress_fn, stop_after)


def resume_point(run_dir: str | Path) -> int:
  """The step `resume(run_dir)` would continue from; a clear error when there is none."""
  run_dir = Path(run_dir)
  if not (run_dir / "config.json").exists() or not (run_dir / "spec.json").exists():
    raise FileNotFoundError(f"{run_dir} is not a c2net train run (no config.json/spec.json)")
  if (run_dir / "run.json").exists():
    raise FileExistsError(f"{run_dir} is a finished run (run.json exists); nothing to resume")
  steps = train_loop.resumable_steps(run_dir / "checkpoints")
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


def _train(
  config: TrainConfig,
  kwargs: dict[str, Any],
  out: Path,
  program: train_loop.Program,
  state: train_loop.LoopState | None,
  meta: dict[str, Any],
  progress_fn: ProgressFn | None,
  stop_after: int | None,
) -> Path:
  """Runs (or continues) the loop, writing metrics, tensorboard scalars, checkpoints and run.json."""
  curve: list[dict[str, Any]] = list(meta.get("curve", []))
  if state is not None:  # metrics logged after the resumed checkpoint are dropped and redone
    storage.write_text(out / "metrics.jsonl", "".join(json.dumps(r) + "\n" for r in curve))
  t_start = time.perf_counter() - meta.get("wall_s", 0.0)
  writer = _tensorboard(
    out / "tensorboard", None if state is None else train_loop.env_steps(state) + 1
  )

  def on_eval(step: int, metrics: dict[str, Any]) -> None:
    record = {
      "step": int(step),
      "wall_s": time.perf_counter() - t_start,
      **{k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0},
    }
    curve.append(record)
    storage.append_jsonl(out / "metrics.jsonl", record)
    if writer is not None:
      for k, v in record.items():
        if k != "step" and math.isfinite(v):
          writer.add_scalar(k, v, global_step=record["step"])
      writer.flush()
    if progress_fn:
      progress_fn(int(step), record)

  def on_checkpoint(step: int, state: train_loop.LoopState, clock: dict[str, float]) -> None:
    train_loop.save_checkpoint(
      out / "checkpoints",
      step,
      program,
      state,
      {"curve": curve, "wall_s": time.perf_counter() - t_start, "clock": clock},
    )

  try:
    state = train_loop.run(
      program,
      state,
      clock=meta.get("clock"),
      on_eval=on_eval,
      on_checkpoint=on_checkpoint,
      checkpoint_every=config.checkpoint_every,
      stop_after=stop_after,
    )
  finally:
    if writer is not None:
      writer.close()
  if int(state.iteration) < program.num_iterations:
    return out  # stopped early (`stop_after`): resumable, no run.json yet
  if train_loop.env_steps(state) < kwargs["num_timesteps"]:
    raise AssertionError(f"trained {train_loop.env_steps(state)} steps, fewer than num_timesteps")
  steps = policy.checkpoint_steps(out)
  total = kwargs["num_timesteps"]
  snapshots = {str(f): _nearest(steps, f * total) for f in config.snapshot_fractions}
  evals = [(r["step"], r.get("eval/episode_reward")) for r in curve if "eval/episode_reward" in r]
  final_return = None
  if config.final_eval_episodes:  # the saved final policy, deterministic, full episodes
    from c2net_jax.evaluate import run_returns

    env = envs.make(config.env, **config.env_overrides)
    final_return = run_returns(out, config.final_eval_episodes, seed=config.seed, env=env)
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
      "wall_s": time.perf_counter() - t_start,
      "device": jax.devices()[0].device_kind,
      "jax": jax.__version__,
      "packages": storage.package_versions(),
    },
  )
  return out


def _nearest(steps: list[int], target: float) -> int | None:
  return min(steps, key=lambda s: abs(s - target)) if steps else None
