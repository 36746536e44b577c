"""`causal_chain`: a cheap pure-JAX env whose transition is a known structural causal model.

It is what logic tests run on and what discovery and the NCM are validated against, so its ground
truth (which input drives which output, and how strongly each action moves each reward) is exposed.

Structure (n states s, actions split into helpful / harmful / irrelevant roles), one step:

    s'_i = decay * s_i + coupling * f(s_{i-1}) + gain * g(a_drive(i)) + noise_std * eps_i
    progress = sum_{k < n_helpful} s'_k          (helpful action k drives state k)
    drift    = - s'_{n-1}                         (harmful actions drive the last state)

with f(x) = x, g(a) = a in the linear variant and f(x) = cos(2x), g(a) = tanh(2a) in the nonlinear
one (cos is non-monotonic, so a linear test cannot see the chain edges while a kernel test can).
Raising a helpful action raises `progress`; raising a harmful action lowers `drift`; irrelevant
actions touch nothing. The env never terminates; Brax's episode wrapper truncates it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from envs.base import REWARD_COMPONENTS, SpecSized
from envs.spec import EnvSpec, check_options


@dataclasses.dataclass(frozen=True)
class CausalChainConfig:
  n_state: int = 6
  n_helpful: int = 2
  n_harmful: int = 1
  n_irrelevant: int = 1
  nonlinear: bool = False
  decay: float = 0.7
  coupling: float = 0.3
  gain: float = 0.5
  noise_std: float = 0.1
  init_std: float = 0.5
  episode_length: int = 200

  def __post_init__(self):
    if self.n_helpful < 1 or self.n_harmful < 0 or self.n_irrelevant < 0:
      raise ValueError("causal_chain needs n_helpful >= 1, n_harmful >= 0, n_irrelevant >= 0")
    if self.n_state < self.n_helpful + 1:
      raise ValueError(
        f"causal_chain needs n_state >= n_helpful + 1 (got {self.n_state}, {self.n_helpful})"
      )
    if not 0.0 <= self.decay < 1.0:
      raise ValueError("causal_chain needs 0 <= decay < 1 so states stay bounded")


class CausalChain(SpecSized, Env):
  """The causal_chain env; see the module docstring for its structural equations."""

  def __init__(self, config: CausalChainConfig = CausalChainConfig(), name: str = "causal_chain"):
    self.config = config
    c = config
    self._n_act = c.n_helpful + c.n_harmful + c.n_irrelevant
    # drive[a, i] = 1 when action a drives state i.
    drive = np.zeros((self._n_act, c.n_state), np.float32)
    for k in range(c.n_helpful):
      drive[k, k] = 1.0
    for h in range(c.n_harmful):
      drive[c.n_helpful + h, c.n_state - 1] = 1.0
    self._drive = jnp.asarray(drive)
    self._drive_np = drive
    roles = ["help"] * c.n_helpful + ["harm"] * c.n_harmful + ["idle"] * c.n_irrelevant
    counts: dict[str, int] = {}
    action_names = []
    for r in roles:
      action_names.append(f"{r}_{counts.get(r, 0)}")
      counts[r] = counts.get(r, 0) + 1
    self.action_roles = tuple(roles)
    spec = EnvSpec(
      name=name,
      obs_size=c.n_state,
      action_size=self._n_act,
      dt=1.0,
      state_names=tuple(f"s{i}" for i in range(c.n_state)),
      action_names=tuple(action_names),
      reward_names=("progress", "drift"),
      episode_length=c.episode_length,
      config=dataclasses.asdict(c),
    )
    super().__init__(spec)

  # --- Brax Env interface (spec, observation_size, action_size: SpecSized) ------------------------
  @property
  def backend(self) -> str:
    return "jax"

  def reset(self, rng: jax.Array) -> State:
    s = self.config.init_std * jax.random.normal(rng, (self.config.n_state,))
    zero = jnp.zeros(())
    info = {REWARD_COMPONENTS: jnp.zeros(2), "rng": jax.random.fold_in(rng, 1)}
    return State(
      pipeline_state=s,
      obs=s,
      reward=zero,
      done=zero,
      metrics={"progress": zero, "drift": zero},
      info=info,
    )

  def step(self, state: State, action: jax.Array) -> State:
    rng, noise_key = jax.random.split(state.info["rng"])
    noise = self.config.noise_std * jax.random.normal(noise_key, (self.config.n_state,))
    outputs = self.mean_outputs(state.obs, action) + jnp.concatenate(
      [noise, self._noise_to_rewards(noise)]
    )
    s_next, comps = outputs[: self.config.n_state], outputs[self.config.n_state :]
    info = dict(state.info)
    info[REWARD_COMPONENTS] = comps
    info["rng"] = rng
    metrics = dict(state.metrics)
    metrics.update(progress=comps[0], drift=comps[1])
    return state.replace(
      pipeline_state=s_next,
      obs=s_next,
      reward=jnp.sum(comps),
      done=jnp.zeros(()),
      metrics=metrics,
      info=info,
    )

  # --- structural equations and ground truth ------------------------------------------------------
  def _f(self, x):
    return jnp.cos(2.0 * x) if self.config.nonlinear else x

  def _g(self, a):
    return jnp.tanh(2.0 * a) if self.config.nonlinear else a

  def _noise_to_rewards(self, noise: jax.Array) -> jax.Array:
    c = self.config
    return jnp.stack([jnp.sum(noise[: c.n_helpful]), -noise[c.n_state - 1]])

  def mean_next_state(self, s: jax.Array, a: jax.Array) -> jax.Array:
    c = self.config
    chain = jnp.concatenate([jnp.zeros(1), self._f(s[:-1])])
    a = jnp.clip(a, -1.0, 1.0)
    return c.decay * s + c.coupling * chain + c.gain * (self._g(a) @ self._drive)

  def mean_outputs(self, s: jax.Array, a: jax.Array) -> jax.Array:
    """Noise-free outputs [s'_0..s'_{n-1}, progress, drift] of inputs (s, a)."""
    c = self.config
    s_next = self.mean_next_state(s, a)
    progress = jnp.sum(s_next[: c.n_helpful])
    drift = -s_next[c.n_state - 1]
    return jnp.concatenate([s_next, jnp.stack([progress, drift])])

  def true_adjacency(self) -> np.ndarray:
    """Boolean [n_inputs, n_outputs]: inputs (states then actions) -> outputs (next states then rewards)."""
    c = self.config
    n, m = c.n_state, self._n_act
    state_adj = np.zeros((n + m, n), bool)
    for i in range(n):
      state_adj[i, i] = c.decay != 0.0
      if i >= 1:
        state_adj[i - 1, i] = c.coupling != 0.0
    state_adj[n:, :] = (self._drive_np != 0) & (c.gain != 0.0)
    progress = state_adj[:, : c.n_helpful].any(axis=1)
    drift = state_adj[:, n - 1]
    return np.concatenate([state_adj, progress[:, None], drift[:, None]], axis=1)

  def true_action_influence(self) -> np.ndarray:
    """Signed immediate effect d reward_k / d a_j at a = 0 (shape [action_size, 2])."""
    jac = jax.jacfwd(self.mean_outputs, argnums=1)(
      jnp.zeros(self.config.n_state), jnp.zeros(self._n_act)
    )
    return np.asarray(jac[self.config.n_state :, :].T)


def make_causal_chain(**overrides: Any) -> CausalChain:
  """The linear causal_chain (options: the fields of `CausalChainConfig`)."""
  return _make("causal_chain", {}, overrides)


def make_causal_chain_nonlinear(**overrides: Any) -> CausalChain:
  """causal_chain with f = cos(2x) on the chain edges and g = tanh(2a) on the action edges."""
  return _make("causal_chain_nonlinear", {"nonlinear": True}, overrides)


def _make(name: str, defaults: dict[str, Any], overrides: dict[str, Any]) -> CausalChain:
  known = {f.name for f in dataclasses.fields(CausalChainConfig)}
  check_options(name, overrides, known)
  return CausalChain(CausalChainConfig(**{**defaults, **overrides}), name=name)
