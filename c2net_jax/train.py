"""Stage `train`: baseline policies with Brax's own PPO and SAC (`brax.training.agents`).

A run directory holds:
  config.json     the resolved `TrainConfig` (preset + overrides) and the Brax keyword arguments
  spec.json       the env spec the policy was trained on (checked again at load time)
  checkpoints/    Brax/orbax checkpoints, one per evaluation (`{step:012d}/`)
  metrics.jsonl   one line per evaluation (Brax's namespaced metric keys)
  run.json        written last: final step, eval curve, snapshot steps, wall time

Under-converged snapshots: evaluations are spaced so that checkpoints exist at the fractions in
`TrainConfig.snapshot_fractions` of the budget; `run.json` maps each fraction to its step.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

import c2net_jax  # noqa: F401  (installs the JAX compatibility shim before Brax trains)
import envs
from c2net_jax import io
from envs.spec import EnvSpec

ALGOS = ("ppo", "sac")

# Hyperparameters. `paper` values follow the Brax training notebook's published settings where it
# has them (humanoid PPO; hopper and walker2d SAC); the other `paper` entries adapt those settings
# (noted per entry). `smoke` budgets are CPU-sized for tests and the quick start.
_PPO_BASE = dict(episode_length=1000, normalize_observations=True, action_repeat=1, unroll_length=10,
                 num_minibatches=8, num_updates_per_batch=4, discounting=0.97, learning_rate=3e-4,
                 entropy_cost=1e-2, num_envs=64, batch_size=64, reward_scaling=1.0)
_SAC_BASE = dict(episode_length=1000, normalize_observations=True, action_repeat=1, discounting=0.99,
                 learning_rate=1e-3, num_envs=16, batch_size=128, grad_updates_per_step=1,
                 min_replay_size=1024, max_replay_size=100_000, reward_scaling=1.0)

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
    ("humanoid", "ppo", "paper"): dict(num_timesteps=50_000_000, episode_length=1000, normalize_observations=True,
                                       action_repeat=1, unroll_length=10, num_minibatches=32, num_updates_per_batch=8,
                                       discounting=0.97, learning_rate=3e-4, entropy_cost=1e-3, num_envs=2048,
                                       batch_size=1024, reward_scaling=0.1),
    # Brax notebook: hopper SAC and walker2d SAC.
    ("hopper", "sac", "paper"): dict(num_timesteps=6_553_600, episode_length=1000, normalize_observations=True,
                                     action_repeat=1, discounting=0.997, learning_rate=6e-4, num_envs=128,
                                     batch_size=512, grad_updates_per_step=64, max_replay_size=1_048_576,
                                     min_replay_size=8192, reward_scaling=30.0),
    ("walker2d", "sac", "paper"): dict(num_timesteps=7_864_320, episode_length=1000, normalize_observations=True,
                                       action_repeat=1, discounting=0.997, learning_rate=6e-4, num_envs=128,
                                       batch_size=128, grad_updates_per_step=32, max_replay_size=1_048_576,
                                       min_replay_size=8192, reward_scaling=5.0),
    # Adapted (ours): the notebook's ant/humanoid PPO settings with the hopper/walker budget.
    ("hopper", "ppo", "paper"): dict(num_timesteps=50_000_000, episode_length=1000, normalize_observations=True,
                                     action_repeat=1, unroll_length=20, num_minibatches=32, num_updates_per_batch=4,
                                     discounting=0.97, learning_rate=3e-4, entropy_cost=1e-2, num_envs=4096,
                                     batch_size=512, reward_scaling=10.0),
    ("walker2d", "ppo", "paper"): dict(num_timesteps=50_000_000, episode_length=1000, normalize_observations=True,
                                       action_repeat=1, unroll_length=20, num_minibatches=32, num_updates_per_batch=4,
                                       discounting=0.97, learning_rate=3e-4, entropy_cost=1e-2, num_envs=4096,
                                       batch_size=512, reward_scaling=10.0),
    ("humanoid", "sac", "paper"): dict(num_timesteps=10_000_000, episode_length=1000, normalize_observations=True,
                                       action_repeat=1, discounting=0.99, learning_rate=6e-4, num_envs=256,
                                       batch_size=512, grad_updates_per_step=32, max_replay_size=1_048_576,
                                       min_replay_size=8192, reward_scaling=1.0),
}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """What to train. `overrides` replace preset entries (Brax `ppo.train` / `sac.train` arguments)."""

  env: str
  algo: str = "ppo"
  preset: str = "smoke"
  seed: int = 0
  num_evals: int = 11
  snapshot_fractions: tuple[float, ...] = (0.1, 0.25, 0.5)
  overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
  env_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    if self.algo not in ALGOS:
      raise ValueError(f"unknown algo {self.algo!r}; known algos: {', '.join(ALGOS)}")
    if self.num_evals < 2:
      raise ValueError("num_evals must be >= 2 (one initial, one final evaluation)")

  def brax_kwargs(self) -> dict[str, Any]:
    """The resolved keyword arguments for Brax's train function."""
    base_env = "causal_chain" if self.env.startswith("causal_chain") else self.env
    key = (base_env, self.algo, self.preset)
    if key not in PRESETS:
      fallback = (base_env, self.algo, "smoke")
      if self.preset != "smoke" and fallback in PRESETS:
        raise ValueError(f"no {self.preset!r} preset for {self.env}/{self.algo}; "
                         f"presets: {sorted({p for (e, a, p) in PRESETS if e == base_env and a == self.algo})}")
      base = dict(_PPO_BASE if self.algo == "ppo" else _SAC_BASE)
      base["num_timesteps"] = 100_000 if self.algo == "ppo" else 20_000
    else:
      base = dict(PRESETS[key])
    known = set(_brax_train_fn(self.algo).__code__.co_varnames)
    unknown = sorted(set(self.overrides) - known)
    if unknown:
      raise ValueError(f"unknown {self.algo} option(s) {unknown}")
    base.update(self.overrides)
    base["seed"] = self.seed
    base["num_evals"] = self.num_evals
    return base


def _brax_train_fn(algo: str) -> Callable[..., Any]:
  if algo == "ppo":
    from brax.training.agents.ppo import train as ppo
    return ppo.train
  from brax.training.agents.sac import train as sac
  return sac.train


def _network_factory(algo: str):
  if algo == "ppo":
    from brax.training.agents.ppo import networks
    return networks.make_ppo_networks, networks.make_inference_fn
  from brax.training.agents.sac import networks
  return networks.make_sac_networks, networks.make_inference_fn


def train_baseline(config: TrainConfig, out_dir: str | Path,
                   progress_fn: Callable[[int, dict[str, float]], None] | None = None) -> Path:
  """Trains a baseline and writes the run directory (see module docstring). Returns its path."""
  out = Path(out_dir)
  if (out / "run.json").exists():
    raise FileExistsError(f"{out} already holds a finished run; choose another --out")
  env = envs.make(config.env, **config.env_overrides)
  spec: EnvSpec = env.spec
  kwargs = config.brax_kwargs()
  kwargs.setdefault("episode_length", spec.episode_length)
  io.write_json(out / "config.json", {"train": config, "brax_kwargs": kwargs})
  io.write_json(out / "spec.json", spec.to_dict())
  ckpt_dir = (out / "checkpoints").resolve()
  curve: list[dict[str, Any]] = []
  t_start = time.perf_counter()

  def on_progress(step: int, metrics: dict[str, Any]) -> None:
    record = {"step": int(step), "wall_s": time.perf_counter() - t_start,
              **{k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0}}
    curve.append(record)
    io.append_jsonl(out / "metrics.jsonl", record)
    if progress_fn:
      progress_fn(int(step), record)

  train_fn = _brax_train_fn(config.algo)
  ckpt_arg = {"save_checkpoint_path": str(ckpt_dir)} if config.algo == "ppo" else {"checkpoint_logdir": str(ckpt_dir)}
  _, params, _ = train_fn(environment=env, progress_fn=on_progress, **ckpt_arg, **kwargs)
  steps = checkpoint_steps(out)
  total = kwargs["num_timesteps"]
  snapshots = {str(f): _nearest(steps, f * total) for f in config.snapshot_fractions}
  evals = [(r["step"], r.get("eval/episode_reward")) for r in curve if "eval/episode_reward" in r]
  io.write_json(out / "run.json", {
      "env": config.env, "algo": config.algo, "preset": config.preset, "seed": config.seed,
      "final_step": steps[-1] if steps else 0, "checkpoint_steps": steps, "snapshots": snapshots,
      "eval_curve": evals, "final_eval_return": evals[-1][1] if evals else None,
      "wall_s": time.perf_counter() - t_start, "device": jax.devices()[0].device_kind,
      "jax": jax.__version__})
  return out


def _nearest(steps: list[int], target: float) -> int | None:
  return min(steps, key=lambda s: abs(s - target)) if steps else None


def checkpoint_steps(run_dir: str | Path) -> list[int]:
  ckpt = Path(run_dir) / "checkpoints"
  if not ckpt.is_dir():
    return []
  # A checkpoint is complete once Brax has written its network config beside the orbax params.
  return sorted(int(p.name) for p in ckpt.iterdir()
                if p.name.isdigit() and any(p.glob("*_network_config.json")))


def _network_from_checkpoint(path: Path, algo: str, spec: EnvSpec):
  """Rebuilds the Brax networks of a checkpoint.

  Brax 0.14.2's own `checkpoint.load_config` fails on the configs it writes (a `None` kernel-init
  name raises KeyError and the observation size is stored as an unserialisable spec), so the
  network is rebuilt here from the JSON and the env spec.
  """
  from brax.training import networks as brax_networks
  from brax.training.acme import running_statistics
  cfg = json.loads((path / f"{algo}_network_config.json").read_text())
  kwargs = dict(cfg["network_factory_kwargs"])
  if "activation" in kwargs:
    kwargs["activation"] = brax_networks.ACTIVATION[kwargs["activation"]]
  for key in [k for k in kwargs if k.endswith("kernel_init_fn")]:
    if kwargs[key] is None:
      del kwargs[key]
    else:
      kwargs[key] = brax_networks.KERNEL_INITIALIZER[kwargs[key]]
  normalize = running_statistics.normalize if cfg["normalize_observations"] else (lambda x, y: x)
  factory = _network_factory(algo)[0]
  return factory(spec.obs_size, spec.action_size, preprocess_observations_fn=normalize, **kwargs)


# A pure, jittable deterministic policy: (params, obs, key) -> action in [-1, 1].
PolicyFn = Callable[[Any, jax.Array, jax.Array], jax.Array]


def load_policy(run_dir: str | Path, step: int | str | None = None,
                expect_spec: EnvSpec | None = None) -> tuple[PolicyFn, Any, EnvSpec]:
  """Loads a trained policy.

  Args:
    run_dir: a `c2net train` run directory.
    step: a checkpoint step, a snapshot fraction such as "0.25", or None for the latest.
    expect_spec: if given, the run's env spec must match it (else ValueError naming the difference).
  Returns:
    (policy_fn, params, spec): `policy_fn(params, obs, key)` is deterministic and jittable.
  """
  run_dir = Path(run_dir).resolve()  # orbax restores from absolute paths only
  if not (run_dir / "spec.json").exists() or not (run_dir / "config.json").exists():
    raise FileNotFoundError(f"{run_dir} is not a c2net train run (no spec.json/config.json)")
  spec = EnvSpec.from_dict(io.read_json(run_dir / "spec.json"))
  if expect_spec is not None:
    problems = spec.compatible_with(expect_spec)
    if problems:
      raise ValueError(f"policy in {run_dir} was trained on {spec.name}, not usable on {expect_spec.name}: "
                       + "; ".join(problems))
  algo = io.read_json(run_dir / "config.json")["train"]["algo"]
  steps = checkpoint_steps(run_dir)
  if not steps:
    raise FileNotFoundError(f"{run_dir} has no checkpoints yet")
  if step is None:
    chosen = steps[-1]
  elif isinstance(step, str) and not step.isdigit():
    run = io.read_json(run_dir / "run.json") if (run_dir / "run.json").exists() else {}
    snaps = run.get("snapshots", {})
    if step not in snaps or snaps[step] is None:
      raise ValueError(f"no snapshot {step!r} in {run_dir}; snapshots: {sorted(snaps)}")
    chosen = int(snaps[step])
  else:
    chosen = int(step)
    if chosen not in steps:
      raise ValueError(f"no checkpoint at step {chosen} in {run_dir}; steps: {steps}")
  from brax.training import checkpoint as brax_checkpoint
  path = run_dir / "checkpoints" / f"{chosen:012d}"
  network = _network_from_checkpoint(path, algo, spec)
  params = brax_checkpoint.load(path)
  make_policy = _network_factory(algo)[1](network)

  def policy_fn(params, obs, key):
    action, _ = make_policy(params, deterministic=True)(obs, key)
    return action

  return policy_fn, params, spec
