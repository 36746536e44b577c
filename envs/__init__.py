"""The env registry: `make(name, **overrides)`, `names()`, `spec(name)`.

Every env is a Brax `Env` with a `.spec` (an `EnvSpec`) and its reward split written to
`state.info["reward_components"]`; see `envs.base`. Besides the envs registered by name, a namespace
(`register_namespace`) builds envs named `PREFIX:TASK`: `playground:CheetahRun` is MuJoCo
Playground's task (`envs.playground`, the optional extra `.[playground]`). `names()` lists the envs
registered by name; `namespaced_names()` the tasks of every namespace, which are built on first use.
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
# prefix -> (factory(task, **overrides), the tasks it offers)
_NAMESPACES: dict[str, tuple[Callable[..., Any], Callable[[], tuple[str, ...]]]] = {}


def register(name: str, factory: Callable[..., Any]) -> None:
  """Adds an env factory (a callable taking keyword overrides) under `name`."""
  _REGISTRY[name] = factory


def register_namespace(
  prefix: str, factory: Callable[..., Any], tasks: Callable[[], tuple[str, ...]]
) -> None:
  """Envs named `prefix:TASK`, built by `factory(TASK, **overrides)`; `tasks()` lists the TASKs."""
  _NAMESPACES[prefix] = (factory, tasks)


def names() -> tuple[str, ...]:
  """The env names registered by name, sorted (the namespaces' tasks: `namespaced_names`)."""
  return tuple(sorted(_REGISTRY))


def namespaced_names() -> tuple[str, ...]:
  """Every namespace's envs, `PREFIX:TASK`, in each namespace's order."""
  return tuple(f"{p}:{t}" for p, (_, tasks) in sorted(_NAMESPACES.items()) for t in tasks())


def _factory(name: str) -> Callable[..., Any]:
  if name in _REGISTRY:
    return _REGISTRY[name]
  prefix, sep, task = name.partition(":")
  if sep and prefix in _NAMESPACES:
    return functools.partial(_NAMESPACES[prefix][0], task)
  spaces = "".join(f", {p}:<task>" for p in sorted(_NAMESPACES))
  raise ValueError(f"unknown env {name!r}; known envs: {', '.join(names())}{spaces}")


def _hashable(overrides: dict[str, Any]) -> dict[str, Any]:
  """Lists as tuples: a tuple option read back from JSON (a run's config.json) is a list, and env
  configs are frozen, hashable dataclasses (the spec cache and jit's static arguments hash them)."""
  return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def make(name: str, **overrides: Any):
  """Builds env `name`; `overrides` set its options (an unknown option is a ValueError)."""
  return _factory(name)(**_hashable(overrides))


@functools.lru_cache(maxsize=None)
def _spec_cached(name: str, frozen_overrides: tuple) -> EnvSpec:
  return make(name, **dict(frozen_overrides)).spec


def spec(name: str, **overrides: Any) -> EnvSpec:
  """The `EnvSpec` of env `name` (built once and cached)."""
  return _spec_cached(name, tuple(sorted(_hashable(overrides).items())))


def _lazy(module: str, fn: str) -> Callable[..., Any]:
  def factory(*args, **overrides):
    import importlib

    return getattr(importlib.import_module(module), fn)(*args, **overrides)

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


def _playground_tasks() -> tuple[str, ...]:
  from envs.playground import DM_CONTROL_SUITE

  return DM_CONTROL_SUITE


register_namespace("playground", _lazy("envs.playground", "make_playground"), _playground_tasks)

__all__ = [
  "EnvSpec",
  "make",
  "names",
  "namespaced_names",
  "spec",
  "register",
  "register_namespace",
  "reward_components",
  "REWARD_COMPONENTS",
  "ComponentEnv",
]
