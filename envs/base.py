"""The env interface shared by every registered env.

Every env is a Brax `Env` (so Brax's PPO/SAC and training wrappers accept it as is) that also
carries an `EnvSpec` and writes its reward split into `state.info["reward_components"]` (a vector in
`spec.reward_names` order whose sum is `state.reward`). Keeping the split in `info` rather than in
`metrics` survives Brax's episode/auto-reset wrappers unchanged.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from envs.spec import EnvSpec

REWARD_COMPONENTS = "reward_components"


class SpecSized:
  """Mixin for a Brax env built from an `EnvSpec`: `spec`, and the sizes Brax asks for, come from it."""

  def __init__(self, spec: EnvSpec):
    self._spec = spec

  @property
  def spec(self) -> EnvSpec:
    return self._spec

  @property
  def observation_size(self) -> int:
    """From the spec: Brax's own property runs a reset op by op (about a minute for humanoid on MJX)."""
    return self._spec.obs_size

  @property
  def action_size(self) -> int:
    return self._spec.action_size


class ComponentEnv(SpecSized, Wrapper):
  """Wraps a Brax env whose `metrics` hold the reward terms, exposing them as one vector.

  Args:
    env: the Brax env.
    spec: its spec; `spec.reward_names[k]` is read from `metrics[metric_keys[k]]`.
    metric_keys: the metric key of each reward component.
  """

  def __init__(self, env: Env, spec: EnvSpec, metric_keys: Sequence[str]):
    Wrapper.__init__(self, env)
    if len(metric_keys) != spec.num_rewards:
      raise ValueError("one metric key per reward component is needed")
    SpecSized.__init__(self, spec)
    self._metric_keys = tuple(metric_keys)

  def _with_components(self, state: State) -> State:
    comps = jnp.stack([jnp.asarray(state.metrics[k], jnp.float32) for k in self._metric_keys])
    info = dict(state.info)
    info[REWARD_COMPONENTS] = comps
    return state.replace(info=info)

  def reset(self, rng: jax.Array) -> State:
    return self._with_components(self.env.reset(rng))

  def step(self, state: State, action: jax.Array) -> State:
    """Brax's step, its leaves strongly typed: Brax's locomotion envs return `done` and the healthy
    reward weakly typed (`jnp.where(c, 0.0, 1.0)`), unlike their reset, so a jitted step would
    compile a second time for the state it returns. The values and dtypes are unchanged."""
    out = self._with_components(self.env.step(state, action))
    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.result_type(x)), out)


def reward_components(state: State) -> jax.Array:
  """The reward split of a state of any registered env (shape [..., num_rewards])."""
  return state.info[REWARD_COMPONENTS]


EnvFactory = Callable[..., Env]
