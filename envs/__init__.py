"""The env registry: `make(name, **overrides)`, `names()`, `spec(name)`.

Every env is a Brax `Env` with a `.spec` (an `EnvSpec`) and its reward split written to
`state.info["reward_components"]`; see `envs.base`.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

from envs import _xla_cpu
from envs._quiet import import_mjx_quietly

_xla_cpu.configure()  # before JAX creates its CPU backend (XLA reads its flags once)
import_mjx_quietly()  # before anything else imports mujoco.mjx

from envs.base import REWARD_COMPONENTS, ComponentEnv, reward_components  # noqa: E402
from envs.spec import EnvSpec  # noqa: E402

_REGISTRY: dict[str, Callable[..., Any]] = {}


def register(name: str, factory: Callable[..., Any]) -> None:
  """Adds an env factory (a callable taking keyword overrides) under `name`."""
  _REGISTRY[name] = factory


def names() -> tuple[str, ...]:
  """The registered env names, sorted."""
  return tuple(sorted(_REGISTRY))


def _factory(name: str) -> Callable[..., Any]:
  if name not in _REGISTRY:
    raise ValueError(f"unknown env {name!r}; known envs: {', '.join(names())}")
  return _REGISTRY[name]


def make(name: str, **overrides: Any):
  """Builds env `name`; `overrides` set its options (an unknown option is a ValueError)."""
  return _factory(name)(**overrides)


@functools.lru_cache(maxsize=None)
def _spec_cached(name: str, frozen_overrides: tuple) -> EnvSpec:
  return make(name, **dict(frozen_overrides)).spec


def spec(name: str, **overrides: Any) -> EnvSpec:
  """The `EnvSpec` of env `name` (built once and cached)."""
  return _spec_cached(name, tuple(sorted(overrides.items())))


def _lazy(module: str, fn: str) -> Callable[..., Any]:
  def factory(**overrides):
    import importlib

    return getattr(importlib.import_module(module), fn)(**overrides)

  factory.__doc__ = f"{module}.{fn}"
  return factory


register("causal_chain", _lazy("envs.causal_chain", "make_causal_chain"))
register("causal_chain_nonlinear", _lazy("envs.causal_chain", "make_causal_chain_nonlinear"))
register("hopper", _lazy("envs.locomotion", "make_hopper"))
register("walker2d", _lazy("envs.locomotion", "make_walker2d"))
register("humanoid", _lazy("envs.locomotion", "make_humanoid"))
register("azureloong_forward", _lazy("envs.azureloong", "make_azureloong_forward"))
register("azureloong_stepping", _lazy("envs.azureloong", "make_azureloong_stepping"))
register("azureloong_team", _lazy("envs.azureloong", "make_azureloong_team"))

__all__ = [
  "EnvSpec",
  "make",
  "names",
  "spec",
  "register",
  "reward_components",
  "REWARD_COMPONENTS",
  "ComponentEnv",
]
