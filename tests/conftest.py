"""Shared fixtures. MJX envs compile slowly on CPU (1-2 min each), so each is built and its jitted
reset/step compiled once per session; JAX's persistent compilation cache is enabled outside the repo."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

_CACHE = os.environ.get("C2NET_JAX_CACHE") or str(Path.home() / ".cache" / "c2net-jax" / "xla")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

import c2net_jax  # noqa: E402, F401  (installs the JAX compatibility shim)
import envs  # noqa: E402


class CompiledEnv:
  """An env with its vmapped reset/step jitted once, shared across tests."""

  def __init__(self, name: str, **overrides):
    self.name = name
    self.env = envs.make(name, **overrides)
    self.spec = self.env.spec
    self.reset = jax.jit(jax.vmap(self.env.reset))
    self.step = jax.jit(jax.vmap(self.env.step))


_ENV_CACHE: dict[str, CompiledEnv] = {}


def compiled_env(name: str) -> CompiledEnv:
  if name not in _ENV_CACHE:
    _ENV_CACHE[name] = CompiledEnv(name)
  return _ENV_CACHE[name]


@pytest.fixture(scope="session")
def get_env():
  """`get_env(name)` -> a session-shared `CompiledEnv`."""
  return compiled_env


@pytest.fixture(scope="session")
def chain_data():
  """20k transitions of the linear causal_chain under a uniform random policy (seed 0)."""
  from c2net_jax.collect import CollectConfig, collect_transitions, random_policy

  env = envs.make("causal_chain")
  return collect_transitions(
    env, random_policy(env.action_size), CollectConfig(num_transitions=20_000, num_envs=64)
  )


@pytest.fixture(scope="session")
def chain_nonlinear_data():
  """20k transitions of causal_chain_nonlinear under a uniform random policy (seed 0)."""
  from c2net_jax.collect import CollectConfig, collect_transitions, random_policy

  env = envs.make("causal_chain_nonlinear")
  return collect_transitions(
    env, random_policy(env.action_size), CollectConfig(num_transitions=20_000, num_envs=64)
  )
