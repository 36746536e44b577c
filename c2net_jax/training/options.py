"""The resumable training loop's options: Brax `ppo.train` / `sac.train` keyword arguments (Brax's names
and defaults) as frozen configs, each value checked once, with errors that name the option."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np


@dataclasses.dataclass(frozen=True)
class _SharedOptions:
  """The arguments Brax's `ppo.train` and `sac.train` share (Brax's names; their defaults agree)."""

  num_timesteps: int
  episode_length: int | None = None
  num_envs: int = 1
  action_repeat: int = 1
  learning_rate: float = 1e-4
  discounting: float = 0.9
  normalize_observations: bool = False
  reward_scaling: float = 1.0
  seed: int = 0
  num_evals: int = 1
  num_eval_envs: int = 128
  deterministic_eval: bool = False

  def __post_init__(self):
    if self.episode_length is None:
      raise ValueError("episode_length must be given")
    _check_fields(self)


@dataclasses.dataclass(frozen=True)
class PPOConfig(_SharedOptions):
  """The Brax `ppo.train` arguments this loop supports (Brax's names and defaults), plus network sizes."""

  entropy_cost: float = 1e-4
  unroll_length: int = 10
  batch_size: int = 32
  num_minibatches: int = 16
  num_updates_per_batch: int = 2
  clipping_epsilon: float = 0.3
  gae_lambda: float = 0.95
  max_grad_norm: float | None = None
  normalize_advantage: bool = True
  vf_loss_coefficient: float = 0.5
  policy_hidden_layer_sizes: tuple[int, ...] = (32,) * 4
  value_hidden_layer_sizes: tuple[int, ...] = (256,) * 5
  # Brax's `make_ppo_networks` arguments (its names and defaults). `tanh_normal`: the MLP outputs
  # the mean and a state-dependent std of a Gaussian squashed by tanh. `normal`: an unsquashed
  # Gaussian with a learned state-independent std that starts at `init_noise_std` (`noise_std_type`
  # "log" learns its log, as Stable-Baselines3 does; "scalar" the std itself); its actions are
  # clipped to [-1, 1] where the policy acts (`policy.load_policy`), and MuJoCo clamps the controls.
  activation: str = "swish"
  distribution_type: str = "tanh_normal"
  noise_std_type: str = "scalar"
  init_noise_std: float = 1.0

  def __post_init__(self):
    super().__post_init__()
    if self.distribution_type == "tanh_normal" and (
      self.noise_std_type != "scalar" or self.init_noise_std != 1.0
    ):
      raise ValueError(
        "noise_std_type and init_noise_std apply only with distribution_type normal (a "
        "tanh_normal policy's std is an output of its network); with distribution_type=tanh_normal "
        "leave them at noise_std_type=scalar init_noise_std=1.0"
      )
    if self.noise_std_type == "log" and self.init_noise_std <= 0:
      raise ValueError(
        f"init_noise_std must be > 0 with noise_std_type log, got {self.init_noise_std}"
      )
    if self.batch_size * self.num_minibatches % self.num_envs:
      raise ValueError(
        f"batch_size * num_minibatches ({self.batch_size} * {self.num_minibatches}) must be "
        f"divisible by num_envs ({self.num_envs})"
      )


@dataclasses.dataclass(frozen=True)
class SACConfig(_SharedOptions):
  """The Brax `sac.train` arguments this loop supports (Brax's names and defaults), plus network sizes."""

  batch_size: int = 256
  tau: float = 0.005
  min_replay_size: int = 0
  max_replay_size: int | None = None
  grad_updates_per_step: int = 1
  hidden_layer_sizes: tuple[int, ...] = (256, 256)

  def __post_init__(self):
    super().__post_init__()
    if self.min_replay_size >= self.num_timesteps:
      raise ValueError("no training would happen: min_replay_size >= num_timesteps")


def _is_int(value: Any) -> bool:
  return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value: Any) -> bool:
  return _is_int(value) or (isinstance(value, (float, np.floating)) and bool(np.isfinite(value)))


# Elementwise activations of Brax's `networks.ACTIVATION` that its checkpoints can name.
_ACTIVATIONS = (
  "swish",
  "silu",
  "relu",
  "tanh",
  "elu",
  "gelu",
  "selu",
  "leaky_relu",
  "softplus",
  "mish",
)
# What each option must be: (test, description for the error). Integer sizes are >= 1.
_SIZE = (lambda v: _is_int(v) and v >= 1, "an integer >= 1")
_RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
  "num_timesteps": _SIZE,
  "num_envs": _SIZE,
  "action_repeat": _SIZE,
  "unroll_length": _SIZE,
  "batch_size": _SIZE,
  "num_minibatches": _SIZE,
  "num_updates_per_batch": _SIZE,
  "grad_updates_per_step": _SIZE,
  "num_evals": _SIZE,
  "num_eval_envs": _SIZE,
  "episode_length": (lambda v: v is None or _SIZE[0](v), "an integer >= 1"),
  "min_replay_size": (lambda v: _is_int(v) and v >= 0, "an integer >= 0"),
  "max_replay_size": (lambda v: v is None or _SIZE[0](v), "an integer >= 1 or null"),
  "seed": (_is_int, "an integer"),
  "learning_rate": (lambda v: _is_number(v) and v > 0, "a finite number > 0"),
  "clipping_epsilon": (lambda v: _is_number(v) and v > 0, "a finite number > 0"),
  "max_grad_norm": (
    lambda v: v is None or (_is_number(v) and v > 0),
    "a finite number > 0 or null",
  ),
  "entropy_cost": (_is_number, "a finite number"),
  "init_noise_std": (_is_number, "a finite number"),
  "distribution_type": (lambda v: v in ("tanh_normal", "normal"), "tanh_normal or normal"),
  "noise_std_type": (lambda v: v in ("scalar", "log"), "scalar or log"),
  "activation": (
    lambda v: isinstance(v, str) and v in _ACTIVATIONS,
    "one of " + ", ".join(_ACTIVATIONS),
  ),
  "reward_scaling": (_is_number, "a finite number"),
  "vf_loss_coefficient": (_is_number, "a finite number"),
  "discounting": (lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
  "gae_lambda": (lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
  "tau": (lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
  "normalize_observations": (lambda v: isinstance(v, (bool, np.bool_)), "true or false"),
  "normalize_advantage": (lambda v: isinstance(v, (bool, np.bool_)), "true or false"),
  "deterministic_eval": (lambda v: isinstance(v, (bool, np.bool_)), "true or false"),
}
_LAYERS = ("policy_hidden_layer_sizes", "value_hidden_layer_sizes", "hidden_layer_sizes")


def _check_value(name: str, value: Any) -> None:
  """ValueError naming option `name` when `value` has the wrong type or is out of range."""
  if name in _LAYERS:
    if not isinstance(value, (list, tuple)) or not all(_is_int(v) and v >= 1 for v in value):
      raise ValueError(f"{name} must be a list of integers >= 1 (layer widths), got {value!r}")
  elif name in _RULES:
    test, what = _RULES[name]
    if not test(value):
      raise ValueError(f"{name} must be {what}, got {value!r}")


def _check_fields(cfg: Any) -> None:
  for f in dataclasses.fields(cfg):
    _check_value(f.name, getattr(cfg, f.name))
    if f.name in _LAYERS:  # JSON gives lists; keep the config hashable
      object.__setattr__(cfg, f.name, tuple(int(v) for v in getattr(cfg, f.name)))


CONFIGS = {"ppo": PPOConfig, "sac": SACConfig}


def options(algo: str) -> tuple[str, ...]:
  """The keyword arguments `make_config(algo, ...)` accepts."""
  return tuple(f.name for f in dataclasses.fields(CONFIGS[algo]))


def check_options(algo: str, names: Any) -> None:
  """ValueError for option names the loop does not take (naming Brax's that it does not support) and, when
  `names` maps names to values, for a value of the wrong type or out of range."""
  bad = sorted(set(names) - set(options(algo)))
  if not bad:
    if isinstance(names, dict):
      for name, value in names.items():
        _check_value(name, value)
    return
  import inspect

  if algo == "ppo":
    from brax.training.agents.ppo.train import train as brax_train
  else:
    from brax.training.agents.sac.train import train as brax_train
  brax_only = [n for n in bad if n in inspect.signature(brax_train).parameters]
  unknown = [n for n in bad if n not in brax_only]
  msg = []
  if unknown:
    msg.append(f"unknown {algo} option(s) {unknown}")
  if brax_only:
    msg.append(f"Brax {algo}.train option(s) {brax_only} not supported by the resumable loop")
  raise ValueError("; ".join(msg) + f"; options: {', '.join(sorted(options(algo)))}")


def make_config(algo: str, kwargs: dict[str, Any]) -> PPOConfig | SACConfig:
  """The loop config from Brax-style keyword arguments; an unknown one is a ValueError."""
  check_options(algo, kwargs)
  return CONFIGS[algo](**kwargs)
