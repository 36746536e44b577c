"""Shared fixtures. MJX envs compile slowly on CPU (1-2 min each), so each is built and its jitted
reset/step compiled once per session; JAX's persistent compilation cache is enabled outside the repo."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

_CACHE = os.environ.get("C2NET_JAX_CACHE") or str(Path.home() / ".cache" / "c2net-jax" / "xla")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# C2NET_TEST_COMPILE_LOG=FILE appends one JSON line per XLA compilation (or cache retrieval): the test
# running it (fixtures count toward the first test that needs them), the program and its seconds.
_COMPILE_LOG = os.environ.get("C2NET_TEST_COMPILE_LOG")
_current_test = "collection"


def pytest_runtest_setup(item):
  """Before the test's fixtures: names the test for the compile log and sets XLA's optimisations.

  A test that steps no MJX env is compile-bound: its programs (causal_chain rollouts, NCM and Brax
  trainings at toy sizes) compile 2-5x faster without XLA's optimisation passes
  (`jax_disable_most_optimizations`) and still run in a fraction of a second. An MJX program runs
  about 100x slower without them, so tests marked `mjx` keep them, as do tests marked `optimized`
  (trainings of tens of thousands of steps). Subprocesses the test starts get the same setting
  through JAX_DISABLE_MOST_OPTIMIZATIONS. The two settings compile different programs and are cached
  apart.
  """
  global _current_test
  _current_test = item.nodeid
  fast = not any(item.get_closest_marker(m) for m in ("mjx", "optimized"))
  jax.config.update("jax_disable_most_optimizations", fast)
  os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1" if fast else "0"


if _COMPILE_LOG:
  import json

  def _log_compile(event: str, seconds: float, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
      with open(_COMPILE_LOG, "a") as f:
        f.write(
          json.dumps({"test": _current_test, "fun": kwargs.get("fun_name"), "s": seconds}) + "\n"
        )

  jax.monitoring.register_event_duration_secs_listener(_log_compile)

import envs  # noqa: E402
from c2net_jax import storage  # noqa: E402
from c2net_jax.training.train import TrainConfig  # noqa: E402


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


def _write_untrained_run(env: str, algo: str, out: Path) -> Path:
  """A run directory as `c2net train` leaves it, holding freshly initialised `algo` networks for `env`
  at step 0 (two layers of 16)."""
  from brax.training import checkpoint as brax_checkpoint
  from brax.training.acme import running_statistics, specs

  spec = envs.spec(env)
  normalize = running_statistics.normalize
  k_policy, k_value = jax.random.split(jax.random.PRNGKey(7))
  normalizer = running_statistics.init_state(specs.Array((spec.obs_size,), jnp.dtype("float32")))
  if algo == "ppo":
    from brax.training.agents.ppo import networks

    factory = functools.partial(
      networks.make_ppo_networks,
      policy_hidden_layer_sizes=(16, 16),
      value_hidden_layer_sizes=(16, 16),
    )
    net = factory(spec.obs_size, spec.action_size, preprocess_observations_fn=normalize)
    params = (normalizer, net.policy_network.init(k_policy), net.value_network.init(k_value))
  else:
    from brax.training.agents.sac import networks

    factory = functools.partial(networks.make_sac_networks, hidden_layer_sizes=(16, 16))
    net = factory(
      observation_size=spec.obs_size,
      action_size=spec.action_size,
      preprocess_observations_fn=normalize,
    )
    params = (normalizer, net.policy_network.init(k_policy))
  config = brax_checkpoint.network_config(
    observation_size=spec.obs_size,
    action_size=spec.action_size,
    normalize_observations=True,
    network_factory=factory,
  )
  brax_checkpoint.save(
    out.resolve() / "checkpoints", 0, jax.device_get(params), config, f"{algo}_network_config.json"
  )
  storage.write_json(out / "spec.json", spec.to_dict())
  storage.write_json(
    out / "config.json", {"train": TrainConfig(env=env, algo=algo), "brax_kwargs": {}}
  )
  return out


@pytest.fixture(scope="session")
def write_untrained_run():
  """`write_untrained_run(env, algo, out)` -> a run directory with untrained networks (no training)."""
  return _write_untrained_run
