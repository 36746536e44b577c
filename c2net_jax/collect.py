"""Stage `collect`: roll a policy in N parallel envs inside one jitted scan and keep every transition.

The true s_t+1 is recorded before any reset (Brax's auto-reset wrapper would overwrite it with the
next episode's first observation), episodes end on termination or at `episode_length`, and a
finished env is reset in place with a fresh key so the data covers many initial states.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from c2net_jax import mesh as mesh_lib
from c2net_jax.data import Transitions, discounted_returns
from envs.base import reward_components

# A policy is a pure function (obs [obs_size], key) -> action [action_size] in [-1, 1].
Policy = Callable[[jax.Array, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class CollectConfig:
  num_transitions: int = 20_000
  num_envs: int = 64
  noise_std: float = 0.1
  gamma: float = 0.99
  episode_length: int | None = None  # None: the env spec's default
  seed: int = 0

  def __post_init__(self):
    for name in ("num_transitions", "num_envs") + (
      ("episode_length",) if self.episode_length is not None else ()
    ):
      value = getattr(self, name)
      if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"collect needs {name} >= 1, got {value!r}")
    if not _finite(self.noise_std) or self.noise_std < 0:
      raise ValueError(f"collect needs a finite noise_std >= 0, got {self.noise_std!r}")
    if not _finite(self.gamma) or not 0.0 <= self.gamma <= 1.0:
      raise ValueError(f"collect needs 0 <= gamma <= 1, got {self.gamma!r}")


def _finite(value: Any) -> bool:
  return (
    isinstance(value, (int, float, np.integer, np.floating))
    and not isinstance(value, bool)
    and math.isfinite(value)
  )


def random_policy(action_size: int) -> Policy:
  """Uniform actions in [-1, 1]: the behaviour policy before any baseline is trained."""

  def policy(obs, key):
    del obs
    return jax.random.uniform(key, (action_size,), minval=-1.0, maxval=1.0)

  return policy


def make_rollout(
  env,
  policy: Policy,
  num_envs: int,
  num_steps: int,
  noise_std: float,
  episode_length: int,
  mesh: Mesh | None = None,
):
  """A jitted function key -> per-step arrays [T, E, ...] of a noisy-policy rollout with resets;
  with a `mesh` (`c2net_jax.mesh`), the envs are split over its devices (the same numbers)."""
  mesh_lib.check_split(num_envs, mesh, "envs")

  shard = functools.partial(mesh_lib.shard_axis, mesh)

  def reset_one(key):
    state = env.reset(key)
    return state, jnp.zeros((), jnp.int32)

  def step_one(carry, key):
    state, t = carry
    k_pol, k_noise, k_reset = jax.random.split(key, 3)
    action = policy(state.obs, k_pol)
    action = jnp.clip(action + noise_std * jax.random.normal(k_noise, action.shape), -1.0, 1.0)
    next_state = env.step(state, action)
    t = t + 1
    terminated = next_state.done > 0.5
    ended = terminated | (t >= episode_length)
    record = dict(
      obs=state.obs,
      action=action,
      next_obs=next_state.obs,
      rewards=reward_components(next_state),
      done=terminated.astype(jnp.float32),
      ended=ended,
    )
    fresh, t0 = reset_one(k_reset)
    next_state = jax.tree.map(lambda a, b: jnp.where(ended, a, b), fresh, next_state)
    t = jnp.where(ended, t0, t)
    return (next_state, t), record

  def rollout(key):
    k_init, k_steps = jax.random.split(key)
    carry = shard(jax.vmap(reset_one)(shard(jax.random.split(k_init, num_envs), 0)), 0)
    keys = jax.random.split(k_steps, num_steps * num_envs).reshape(num_steps, num_envs, -1)

    def scan_step(carry, keys_t):
      carry, record = jax.vmap(step_one)(shard(carry, 0), shard(keys_t, 0))
      return shard(carry, 0), shard(record, 0)

    _, records = jax.lax.scan(scan_step, carry, shard(keys, 1))
    return shard(records, 1)

  return jax.jit(rollout)


def collect_transitions(
  env,
  policy: Policy,
  config: CollectConfig = CollectConfig(),
  progress_fn: Callable[[str, dict[str, Any]], None] | None = None,
  meta: dict[str, Any] | None = None,
  mesh: Mesh | None = None,
) -> Transitions:
  """Collects `config.num_transitions` transitions (rounded up to a multiple of `num_envs`); with a
  `mesh`, the envs are stepped split over its devices and the records gathered to the host once."""
  spec = env.spec
  episode_length = config.episode_length or spec.episode_length
  num_steps = math.ceil(config.num_transitions / config.num_envs)
  rollout = make_rollout(
    env, policy, config.num_envs, num_steps, config.noise_std, episode_length, mesh
  )
  key = jax.random.PRNGKey(config.seed)
  t0 = time.perf_counter()
  compiled = rollout.lower(key).compile()
  compile_s = time.perf_counter() - t0
  if progress_fn:
    progress_fn("compiled", {"compile_s": compile_s})
  t0 = time.perf_counter()
  rec = jax.device_get(jax.block_until_ready(compiled(key)))
  run_s = time.perf_counter() - t0
  if progress_fn:
    progress_fn(
      "collected", {"run_s": run_s, "steps_per_s": num_steps * config.num_envs / max(run_s, 1e-9)}
    )
  if not np.all(np.isfinite(rec["next_obs"])):
    raise FloatingPointError(f"{spec.name}: the rollout produced non-finite observations")
  ended = np.asarray(rec["ended"])
  returns = discounted_returns(np.asarray(rec["rewards"]), ended, config.gamma)
  # Episode ids: per env, count episodes ended before each step.
  starts = np.concatenate(
    [np.zeros((1, config.num_envs), np.int64), np.cumsum(ended, axis=0)[:-1]], axis=0
  )
  episode_id = starts * config.num_envs + np.arange(config.num_envs)[None, :]

  def flat(x):  # [T, E, ...] -> [E*T, ...] env-major, so each env's stream stays contiguous
    x = np.asarray(x)
    return np.swapaxes(x, 0, 1).reshape((-1,) + x.shape[2:])[: config.num_transitions]

  info = dict(meta or {})
  info.update(
    collect=dataclasses.asdict(config),
    episode_length=episode_length,
    compile_s=compile_s,
    run_s=run_s,
  )
  return Transitions(
    obs=flat(rec["obs"]),
    action=flat(rec["action"]),
    next_obs=flat(rec["next_obs"]),
    rewards=flat(rec["rewards"]),
    done=flat(rec["done"]),
    episode_id=flat(episode_id),
    returns=flat(returns),
    spec=spec,
    meta=info,
  )
