"""Resumable PPO and SAC training loops, assembled from Brax's public building blocks.

Brax's `ppo.train` / `sac.train` keep their loop state (optimiser state, env state, PRNG key, replay
buffer) in local variables, and their restore path reloads only the network params, so a killed run
cannot continue where it stopped. This module mirrors their math and key splitting (Brax 0.14.2:
`ppo/train.py`, `sac/train.py`, `acting.Evaluator`) with the same keyword arguments and defaults
(`PPOConfig`, `SACConfig`), but holds the whole loop state in one pytree, `LoopState`, which a
checkpoint saves and `load_checkpoint` restores bit for bit.

Single device only: Brax `pmap`s over local devices; here every function is `jit`ted for the
default device (the same computation as Brax's on one device). Not supported (a ValueError names
them): vision, domain randomisation, adaptive-KL learning-rate schedules, resets between evals,
distributional critics and training-metric logging.

A checkpoint is a directory `checkpoints/{step:012d}/`:
  orbax params + {algo}_network_config.json   Brax's own checkpoint format (what `load_policy` reads)
  loop_state.npz                              every leaf of `LoopState`, in `jax.tree.leaves` order
  loop_state.json                             step, iteration, leaf count and the caller's metadata
It is written into a temporary sibling directory and renamed into place, so a run killed while
writing leaves no half-written checkpoint under a step name. The loop state (large for SAC: it
holds the replay buffer) is kept in the newest `LOOP_STATES_KEPT` checkpoints only; older ones
keep their params.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax

from c2net_jax import storage

Metrics = dict[str, Any]
LOOP_STATE = "loop_state.npz"
LOOP_META = "loop_state.json"
LOOP_STATES_KEPT = 2


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """The Brax `ppo.train` arguments this loop supports (Brax's names and defaults), plus network sizes."""

  num_timesteps: int
  episode_length: int | None = None
  num_envs: int = 1
  action_repeat: int = 1
  learning_rate: float = 1e-4
  entropy_cost: float = 1e-4
  discounting: float = 0.9
  unroll_length: int = 10
  batch_size: int = 32
  num_minibatches: int = 16
  num_updates_per_batch: int = 2
  normalize_observations: bool = False
  reward_scaling: float = 1.0
  clipping_epsilon: float = 0.3
  gae_lambda: float = 0.95
  max_grad_norm: float | None = None
  normalize_advantage: bool = True
  vf_loss_coefficient: float = 0.5
  seed: int = 0
  num_evals: int = 1
  num_eval_envs: int = 128
  deterministic_eval: bool = False
  policy_hidden_layer_sizes: tuple[int, ...] = (32,) * 4
  value_hidden_layer_sizes: tuple[int, ...] = (256,) * 5

  def __post_init__(self):
    if self.episode_length is None:
      raise ValueError("episode_length must be given")
    _check_fields(self)
    if self.batch_size * self.num_minibatches % self.num_envs:
      raise ValueError(
        f"batch_size * num_minibatches ({self.batch_size} * {self.num_minibatches}) must be "
        f"divisible by num_envs ({self.num_envs})"
      )


@dataclasses.dataclass(frozen=True)
class SACConfig:
  """The Brax `sac.train` arguments this loop supports (Brax's names and defaults), plus network sizes."""

  num_timesteps: int
  episode_length: int | None = None
  num_envs: int = 1
  action_repeat: int = 1
  learning_rate: float = 1e-4
  discounting: float = 0.9
  batch_size: int = 256
  normalize_observations: bool = False
  reward_scaling: float = 1.0
  tau: float = 0.005
  min_replay_size: int = 0
  max_replay_size: int | None = None
  grad_updates_per_step: int = 1
  seed: int = 0
  num_evals: int = 1
  num_eval_envs: int = 128
  deterministic_eval: bool = False
  hidden_layer_sizes: tuple[int, ...] = (256, 256)

  def __post_init__(self):
    if self.episode_length is None:
      raise ValueError("episode_length must be given")
    _check_fields(self)
    if self.min_replay_size >= self.num_timesteps:
      raise ValueError("no training would happen: min_replay_size >= num_timesteps")


def _is_int(value: Any) -> bool:
  return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value: Any) -> bool:
  return _is_int(value) or (isinstance(value, (float, np.floating)) and bool(np.isfinite(value)))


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


@flax.struct.dataclass
class LoopState:
  """Everything the loop carries from one epoch to the next."""

  training_state: Any  # Brax's TrainingState: params, optimiser state(s), normaliser, env_steps
  env_state: Any  # the batched, wrapped training env state
  buffer_state: Any  # SAC's replay buffer; () for PPO
  key: jax.Array  # the loop's PRNG key (Brax's `local_key`)
  eval_key: jax.Array  # the evaluator's PRNG key
  iteration: jax.Array  # int32: training epochs done


@dataclasses.dataclass(frozen=True, eq=False)
class Program:
  """The jitted pieces of one training run (built once per env and config)."""

  algo: str
  config: PPOConfig | SACConfig
  environment: Any
  make_policy: Callable[..., Any]  # Brax's make_inference_fn(network)
  network_factory: Callable[..., Any]
  num_iterations: int  # training epochs (= evaluations after the initial one)
  init: Callable[[], LoopState]  # the fresh state, before the initial evaluation
  start: Callable[[LoopState], LoopState]  # after the initial evaluation (SAC: prefill the buffer)
  epoch: Callable[[LoopState], tuple[LoopState, Metrics]]
  eval_unroll: Callable[[Any, jax.Array], Any]  # (policy params, key) -> Brax EvalMetrics
  policy_params: Callable[[Any], tuple]  # TrainingState -> the params tuple Brax checkpoints hold
  env_steps_per_epoch: int

  def network_config(self):
    from brax.training import checkpoint as brax_checkpoint

    return brax_checkpoint.network_config(
      observation_size=self.environment.observation_size,
      action_size=self.environment.action_size,
      normalize_observations=self.config.normalize_observations,
      network_factory=self.network_factory,
    )


def _strip_weak_type(tree: Any) -> Any:
  """As Brax's training loops do: strong dtypes, so jit traces once."""

  def f(leaf):
    leaf = jnp.asarray(leaf)
    return jnp.astype(leaf, leaf.dtype)

  return jax.tree.map(f, tree)


def _fresh(state: LoopState) -> LoopState:
  """A fresh state with strong dtypes and one buffer per leaf (SAC's target_q_params start as q_params,
  and a donated argument may not hold one buffer twice)."""
  return jax.tree.map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype, copy=True), state)


def _wrap(environment: Any, config: PPOConfig | SACConfig):
  from brax import envs as brax_envs

  return brax_envs.training.wrap(
    environment, episode_length=config.episode_length, action_repeat=config.action_repeat
  )


def _make_eval_unroll(
  environment: Any, config: PPOConfig | SACConfig, make_policy: Callable[..., Any]
):
  """Brax's `acting.Evaluator` unroll as a pure function of (params, key)."""
  from brax import envs as brax_envs
  from brax.training import acting

  eval_env = brax_envs.training.EvalWrapper(_wrap(environment, config))

  def eval_unroll(params, key):
    state = eval_env.reset(jax.random.split(key, config.num_eval_envs))
    state = acting.generate_unroll(
      eval_env,
      state,
      make_policy(params, deterministic=config.deterministic_eval),
      key,
      unroll_length=config.episode_length // config.action_repeat,
    )[0]
    return state.info["eval_metrics"]

  return jax.jit(eval_unroll)


def _initial_keys(seed: int) -> tuple[jax.Array, jax.Array]:
  """Brax's first split: (global_key, local_key) of process 0."""
  global_key, local_key = jax.random.split(jax.random.PRNGKey(seed))
  return global_key, jax.random.fold_in(local_key, 0)


def make_ppo(environment: Any, c: PPOConfig) -> Program:
  """Brax `ppo.train`'s loop (same math, same key splitting) as a `Program`."""
  from brax.training import acting, gradients
  from brax.training import types as brax_types
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.ppo import losses as ppo_losses
  from brax.training.agents.ppo import networks as ppo_networks
  from brax.training.agents.ppo.train import TrainingState

  env_step_per_training_step = c.batch_size * c.unroll_length * c.num_minibatches * c.action_repeat
  num_iterations = max(c.num_evals - 1, 1)
  steps_per_epoch = int(np.ceil(c.num_timesteps / (num_iterations * env_step_per_training_step)))
  env = _wrap(environment, c)
  obs_shape = (environment.observation_size,)
  normalize = running_statistics.normalize if c.normalize_observations else (lambda x, y: x)
  network_factory = functools.partial(
    ppo_networks.make_ppo_networks,
    policy_hidden_layer_sizes=c.policy_hidden_layer_sizes,
    value_hidden_layer_sizes=c.value_hidden_layer_sizes,
  )
  network = network_factory(
    obs_shape, environment.action_size, preprocess_observations_fn=normalize
  )
  make_policy = ppo_networks.make_inference_fn(network)
  optimizer = optax.adam(learning_rate=c.learning_rate)
  if c.max_grad_norm is not None:
    optimizer = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optimizer)
  loss_fn = functools.partial(
    ppo_losses.compute_ppo_loss,
    ppo_network=network,
    entropy_cost=c.entropy_cost,
    discounting=c.discounting,
    reward_scaling=c.reward_scaling,
    gae_lambda=c.gae_lambda,
    clipping_epsilon=c.clipping_epsilon,
    normalize_advantage=c.normalize_advantage,
    vf_coefficient=c.vf_loss_coefficient,
  )
  loss_and_pgrad_fn = gradients.loss_and_pgrad(loss_fn, pmap_axis_name=None, has_aux=True)

  def minibatch_step(carry, data, normalizer_params):
    optimizer_state, params, key = carry
    key, key_loss = jax.random.split(key)
    (_, metrics), grads = loss_and_pgrad_fn(params, normalizer_params, data, key_loss)
    metrics["learning_rate"] = jnp.array(c.learning_rate)
    updates, optimizer_state = optimizer.update(grads, optimizer_state)
    return (optimizer_state, optax.apply_updates(params, updates), key), metrics

  def sgd_step(carry, unused_t, data, normalizer_params):
    optimizer_state, params, key = carry
    key, key_perm, key_grad = jax.random.split(key, 3)

    def convert_data(x):
      x = jax.random.permutation(key_perm, x)
      return jnp.reshape(x, (c.num_minibatches, -1) + x.shape[1:])

    (optimizer_state, params, _), metrics = jax.lax.scan(
      functools.partial(minibatch_step, normalizer_params=normalizer_params),
      (optimizer_state, params, key_grad),
      jax.tree.map(convert_data, data),
      length=c.num_minibatches,
    )
    return (optimizer_state, params, key), metrics

  def training_step(carry, unused_t):
    training_state, state, key = carry
    key_sgd, key_generate_unroll, new_key = jax.random.split(key, 3)
    policy = make_policy(
      (training_state.normalizer_params, training_state.params.policy, training_state.params.value)
    )

    def f(carry, unused_t):
      current_state, current_key = carry
      current_key, next_key = jax.random.split(current_key)
      next_state, data = acting.generate_unroll(
        env,
        current_state,
        policy,
        current_key,
        c.unroll_length,
        extra_fields=("truncation", "episode_metrics", "episode_done"),
      )
      return (next_state, next_key), data

    (state, _), data = jax.lax.scan(
      f, (state, key_generate_unroll), (), length=c.batch_size * c.num_minibatches // c.num_envs
    )
    data = jax.tree.map(lambda x: jnp.swapaxes(x, 1, 2), data)
    data = jax.tree.map(lambda x: jnp.reshape(x, (-1,) + x.shape[2:]), data)
    normalizer_params = running_statistics.update(
      training_state.normalizer_params, data.observation
    )
    (optimizer_state, params, _), metrics = jax.lax.scan(
      functools.partial(sgd_step, data=data, normalizer_params=normalizer_params),
      (training_state.optimizer_state, training_state.params, key_sgd),
      (),
      length=c.num_updates_per_batch,
    )
    new_training_state = TrainingState(
      optimizer_state=optimizer_state,
      params=params,
      normalizer_params=normalizer_params,
      env_steps=training_state.env_steps + env_step_per_training_step,
    )
    return (new_training_state, state, new_key), metrics

  def epoch(s: LoopState) -> tuple[LoopState, Metrics]:
    epoch_key, key = jax.random.split(s.key)
    epoch_key = jax.random.split(epoch_key, 1)[0]  # Brax: one key per device
    (training_state, env_state, _), metrics = jax.lax.scan(
      training_step, (s.training_state, s.env_state, epoch_key), (), length=steps_per_epoch
    )
    s = s.replace(
      training_state=training_state, env_state=env_state, key=key, iteration=s.iteration + 1
    )
    return _strip_weak_type(s), jax.tree.map(jnp.mean, metrics)

  def init() -> LoopState:
    global_key, local_key = _initial_keys(c.seed)
    local_key, key_env, eval_key = jax.random.split(local_key, 3)
    key_policy, key_value = jax.random.split(global_key)
    env_state = jax.jit(env.reset)(jax.random.split(key_env, c.num_envs))
    params = ppo_losses.PPONetworkParams(
      policy=network.policy_network.init(key_policy), value=network.value_network.init(key_value)
    )
    training_state = TrainingState(
      optimizer_state=optimizer.init(params),
      params=params,
      normalizer_params=running_statistics.init_state(specs.Array(obs_shape, jnp.dtype("float32"))),
      env_steps=brax_types.UInt64(hi=0, lo=0),
    )
    return _fresh(
      LoopState(
        training_state=training_state,
        env_state=env_state,
        buffer_state=(),
        key=local_key,
        eval_key=eval_key,
        iteration=jnp.int32(0),
      )
    )

  return Program(
    algo="ppo",
    config=c,
    environment=environment,
    make_policy=make_policy,
    network_factory=network_factory,
    num_iterations=num_iterations,
    init=init,
    start=lambda s: s,
    epoch=jax.jit(epoch, donate_argnums=0),
    eval_unroll=_make_eval_unroll(environment, c, make_policy),
    policy_params=lambda ts: (ts.normalizer_params, ts.params.policy, ts.params.value),
    env_steps_per_epoch=steps_per_epoch * env_step_per_training_step,
  )


def make_sac(environment: Any, c: SACConfig) -> Program:
  """Brax `sac.train`'s loop (same math, same key splitting) as a `Program`."""
  from brax.training import acting, gradients, replay_buffers
  from brax.training import types as brax_types
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.sac import losses as sac_losses
  from brax.training.agents.sac import networks as sac_networks
  from brax.training.agents.sac.train import TrainingState

  max_replay_size = c.max_replay_size or c.num_timesteps
  env_steps_per_actor_step = c.action_repeat * c.num_envs
  num_prefill_actor_steps = -(-c.min_replay_size // c.num_envs)
  num_prefill_env_steps = num_prefill_actor_steps * env_steps_per_actor_step
  if c.num_timesteps < num_prefill_env_steps:
    raise ValueError(
      f"num_timesteps ({c.num_timesteps}) is below the replay prefill ({num_prefill_env_steps} steps)"
    )
  num_iterations = max(c.num_evals - 1, 1)
  steps_per_epoch = -(
    -(c.num_timesteps - num_prefill_env_steps) // (num_iterations * env_steps_per_actor_step)
  )
  env = _wrap(environment, c)
  obs_size = env.observation_size
  action_size = env.action_size
  normalize = running_statistics.normalize if c.normalize_observations else (lambda x, y: x)
  network_factory = functools.partial(
    sac_networks.make_sac_networks, hidden_layer_sizes=c.hidden_layer_sizes
  )
  network = network_factory(
    observation_size=obs_size, action_size=action_size, preprocess_observations_fn=normalize
  )
  make_policy = sac_networks.make_inference_fn(network)
  alpha_optimizer = optax.adam(learning_rate=3e-4)
  policy_optimizer = optax.adam(learning_rate=c.learning_rate)
  q_optimizer = optax.adam(learning_rate=c.learning_rate)
  dummy_obs, dummy_action = jnp.zeros((obs_size,)), jnp.zeros((action_size,))
  replay_buffer = replay_buffers.UniformSamplingQueue(
    max_replay_size=max_replay_size,
    dummy_data_sample=brax_types.Transition(
      observation=dummy_obs,
      action=dummy_action,
      reward=0.0,
      discount=0.0,
      next_observation=dummy_obs,
      extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}},
    ),
    sample_batch_size=c.batch_size * c.grad_updates_per_step,
  )
  alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
    sac_network=network,
    reward_scaling=c.reward_scaling,
    discounting=c.discounting,
    action_size=action_size,
  )
  alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_optimizer, pmap_axis_name=None)
  critic_update = gradients.gradient_update_fn(critic_loss, q_optimizer, pmap_axis_name=None)
  actor_update = gradients.gradient_update_fn(actor_loss, policy_optimizer, pmap_axis_name=None)

  def sgd_step(carry, transitions):
    ts, key = carry
    key, key_alpha, key_critic, key_actor = jax.random.split(key, 4)
    alpha_loss_v, alpha_params, alpha_optimizer_state = alpha_update(
      ts.alpha_params,
      ts.policy_params,
      ts.normalizer_params,
      transitions,
      key_alpha,
      optimizer_state=ts.alpha_optimizer_state,
    )
    alpha = jnp.exp(ts.alpha_params)
    critic_loss_v, q_params, q_optimizer_state = critic_update(
      ts.q_params,
      ts.policy_params,
      ts.normalizer_params,
      ts.target_q_params,
      alpha,
      transitions,
      key_critic,
      optimizer_state=ts.q_optimizer_state,
    )
    actor_loss_v, policy_params, policy_optimizer_state = actor_update(
      ts.policy_params,
      ts.normalizer_params,
      ts.q_params,
      alpha,
      transitions,
      key_actor,
      optimizer_state=ts.policy_optimizer_state,
    )
    target_q_params = jax.tree.map(
      lambda x, y: x * (1 - c.tau) + y * c.tau, ts.target_q_params, q_params
    )
    metrics = {
      "critic_loss": critic_loss_v,
      "actor_loss": actor_loss_v,
      "alpha_loss": alpha_loss_v,
      "alpha": jnp.exp(alpha_params),
    }
    ts = TrainingState(
      policy_optimizer_state=policy_optimizer_state,
      policy_params=policy_params,
      q_optimizer_state=q_optimizer_state,
      q_params=q_params,
      target_q_params=target_q_params,
      gradient_steps=ts.gradient_steps + 1,
      env_steps=ts.env_steps,
      alpha_optimizer_state=alpha_optimizer_state,
      alpha_params=alpha_params,
      normalizer_params=ts.normalizer_params,
    )
    return (ts, key), metrics

  def get_experience(ts, env_state, buffer_state, key):
    policy = make_policy((ts.normalizer_params, ts.policy_params))
    env_state, transitions = acting.actor_step(
      env, env_state, policy, key, extra_fields=("truncation",)
    )
    normalizer_params = running_statistics.update(ts.normalizer_params, transitions.observation)
    buffer_state = replay_buffer.insert(buffer_state, transitions)
    ts = ts.replace(
      normalizer_params=normalizer_params, env_steps=ts.env_steps + env_steps_per_actor_step
    )
    return ts, env_state, buffer_state

  def training_step(ts, env_state, buffer_state, key):
    experience_key, training_key = jax.random.split(key)
    ts, env_state, buffer_state = get_experience(ts, env_state, buffer_state, experience_key)
    buffer_state, transitions = replay_buffer.sample(buffer_state)
    transitions = jax.tree.map(
      lambda x: jnp.reshape(x, (c.grad_updates_per_step, -1) + x.shape[1:]), transitions
    )
    (ts, _), metrics = jax.lax.scan(sgd_step, (ts, training_key), transitions)
    metrics["buffer_current_size"] = replay_buffer.size(buffer_state)
    return ts, env_state, buffer_state, metrics

  def start(s: LoopState) -> LoopState:
    prefill_key, key = jax.random.split(s.key)

    def f(carry, unused):
      ts, env_state, buffer_state, k = carry
      k, new_key = jax.random.split(k)
      ts, env_state, buffer_state = get_experience(ts, env_state, buffer_state, k)
      return (ts, env_state, buffer_state, new_key), ()

    (ts, env_state, buffer_state, _), _ = jax.lax.scan(
      f,
      (s.training_state, s.env_state, s.buffer_state, jax.random.split(prefill_key, 1)[0]),
      (),
      length=num_prefill_actor_steps,
    )
    s = s.replace(training_state=ts, env_state=env_state, buffer_state=buffer_state, key=key)
    return _strip_weak_type(s)

  def epoch(s: LoopState) -> tuple[LoopState, Metrics]:
    epoch_key, key = jax.random.split(s.key)

    def f(carry, unused_t):
      ts, es, bs, k = carry
      k, new_key = jax.random.split(k)
      ts, es, bs, metrics = training_step(ts, es, bs, k)
      return (ts, es, bs, new_key), metrics

    (ts, env_state, buffer_state, _), metrics = jax.lax.scan(
      f,
      (s.training_state, s.env_state, s.buffer_state, jax.random.split(epoch_key, 1)[0]),
      (),
      length=steps_per_epoch,
    )
    s = s.replace(
      training_state=ts,
      env_state=env_state,
      buffer_state=buffer_state,
      key=key,
      iteration=s.iteration + 1,
    )
    return _strip_weak_type(s), jax.tree.map(jnp.mean, metrics)

  def init() -> LoopState:
    rng, _ = jax.random.split(
      jax.random.PRNGKey(c.seed)
    )  # Brax splits off a randomisation key first
    global_key, local_key = jax.random.split(rng)
    local_key = jax.random.fold_in(local_key, 0)
    key_policy, key_q = jax.random.split(global_key)
    log_alpha = jnp.asarray(0.0, dtype=jnp.float32)
    policy_params = network.policy_network.init(key_policy)
    q_params = network.q_network.init(key_q)
    training_state = TrainingState(
      policy_optimizer_state=policy_optimizer.init(policy_params),
      policy_params=policy_params,
      q_optimizer_state=q_optimizer.init(q_params),
      q_params=q_params,
      target_q_params=q_params,
      gradient_steps=brax_types.UInt64(hi=0, lo=0),
      env_steps=brax_types.UInt64(hi=0, lo=0),
      alpha_optimizer_state=alpha_optimizer.init(log_alpha),
      alpha_params=log_alpha,
      normalizer_params=running_statistics.init_state(
        specs.Array((obs_size,), jnp.dtype("float32"))
      ),
    )
    local_key, rb_key, env_key, eval_key = jax.random.split(local_key, 4)
    env_state = jax.jit(env.reset)(jax.random.split(env_key, c.num_envs))
    buffer_state = jax.jit(replay_buffer.init)(jax.random.split(rb_key, 1)[0])
    return _fresh(
      LoopState(
        training_state=training_state,
        env_state=env_state,
        buffer_state=buffer_state,
        key=local_key,
        eval_key=eval_key,
        iteration=jnp.int32(0),
      )
    )

  return Program(
    algo="sac",
    config=c,
    environment=environment,
    make_policy=make_policy,
    network_factory=network_factory,
    num_iterations=num_iterations,
    init=init,
    start=jax.jit(start, donate_argnums=0),
    epoch=jax.jit(epoch, donate_argnums=0),
    eval_unroll=_make_eval_unroll(environment, c, make_policy),
    policy_params=lambda ts: (ts.normalizer_params, ts.policy_params),
    env_steps_per_epoch=steps_per_epoch * env_steps_per_actor_step,
  )


def make_program(environment: Any, algo: str, kwargs: dict[str, Any]) -> Program:
  """The `Program` for `algo` ("ppo" or "sac") with Brax-style keyword arguments."""
  config = make_config(algo, kwargs)
  return (make_ppo if algo == "ppo" else make_sac)(environment, config)


def evaluate(
  program: Program, state: LoopState, training_metrics: Metrics
) -> tuple[LoopState, Metrics, float]:
  """One evaluation as Brax's `Evaluator.run_evaluation` does it; returns (state, metrics, seconds)."""
  eval_key, unroll_key = jax.random.split(state.eval_key)
  t = time.perf_counter()
  em = program.eval_unroll(program.policy_params(state.training_state), unroll_key)
  em = jax.tree.map(np.asarray, jax.block_until_ready(em))
  seconds = time.perf_counter() - t
  lengths = np.maximum(em.episode_steps, 1.0).astype(float)
  metrics: Metrics = {}
  for fn, suffix in ((np.mean, ""), (np.std, "_std")):
    for name, value in em.episode_metrics.items():
      metrics[f"eval/episode_{name}{suffix}"] = fn(
        value / lengths if name.endswith("per_step") else value
      )
  metrics["eval/avg_episode_length"] = np.mean(em.episode_steps)
  metrics["eval/std_episode_length"] = np.std(em.episode_steps)
  metrics["eval/epoch_eval_time"] = seconds
  metrics["eval/sps"] = program.config.episode_length * program.config.num_eval_envs / seconds
  return state.replace(eval_key=eval_key), {**training_metrics, **metrics}, seconds


def env_steps(state: LoopState) -> int:
  return int(state.training_state.env_steps)


def run(
  program: Program,
  state: LoopState | None = None,
  *,
  clock: dict[str, float] | None = None,
  on_eval: Callable[[int, Metrics], None] = lambda step, metrics: None,
  on_checkpoint: Callable[[int, LoopState, dict[str, float]], None] = lambda step, state, clock: (
    None
  ),
  checkpoint_every: int = 1,
  stop_after: int | None = None,
) -> LoopState:
  """Runs the loop from `state` (None: a fresh start with the initial evaluation) to the end.

  After every epoch: evaluate, `on_eval(step, metrics)`, then (every `checkpoint_every`-th epoch
  and the last) `on_checkpoint(step, state, clock)`, where `clock` holds the host-side wall-time
  counters to save with it and pass back as `clock` on resume. `stop_after` returns after that
  many epochs of this call (a time-limited job, or a test's simulated kill). Host-side only.
  """
  clock = dict(clock or {"training_walltime": 0.0, "eval_walltime": 0.0})
  if state is None:
    state = program.init()
    if program.config.num_evals > 1:
      state, metrics, seconds = evaluate(program, state, {})
      clock["eval_walltime"] += seconds
      on_eval(0, {"eval/walltime": clock["eval_walltime"], **metrics})
    state = jax.block_until_ready(program.start(state))
  done = 0
  while int(state.iteration) < program.num_iterations and (stop_after is None or done < stop_after):
    t = time.perf_counter()
    state, loss_metrics = program.epoch(state)
    loss_metrics = jax.tree.map(lambda x: float(np.mean(x)), jax.block_until_ready(loss_metrics))
    seconds = time.perf_counter() - t
    clock["training_walltime"] += seconds
    training_metrics = {
      "training/sps": program.env_steps_per_epoch / seconds,
      "training/walltime": clock["training_walltime"],
      **{f"training/{k}": v for k, v in loss_metrics.items()},
    }
    step = env_steps(state)
    state, metrics, eval_seconds = evaluate(program, state, training_metrics)
    clock["eval_walltime"] += eval_seconds
    on_eval(step, {"eval/walltime": clock["eval_walltime"], **metrics})
    it = int(state.iteration)
    if it % checkpoint_every == 0 or it == program.num_iterations:
      on_checkpoint(step, state, dict(clock))
    done += 1
  return state


# ------------------------------------------------------------------------------------------------
# Checkpoints


def _step_dirs(root: Path) -> list[Path]:
  return (
    sorted(
      (p for p in root.iterdir() if p.name.isdigit() and p.is_dir()), key=lambda p: int(p.name)
    )
    if root.is_dir()
    else []
  )


def resumable_steps(root: str | Path) -> list[int]:
  """Steps of the checkpoints under `root` that hold a loop state, ascending."""
  return [
    int(p.name)
    for p in _step_dirs(Path(root))
    if (p / LOOP_STATE).exists() and (p / LOOP_META).exists()
  ]


def clear_partial(root: str | Path) -> None:
  """Removes temporary directories left by a run killed while writing a checkpoint."""
  root = Path(root)
  if root.is_dir():
    for p in root.glob(".tmp-*"):
      shutil.rmtree(p, ignore_errors=True)


def save_checkpoint(
  root: str | Path,
  step: int,
  program: Program,
  state: LoopState,
  meta: dict[str, Any] | None = None,
) -> Path:
  """Writes checkpoint `root/{step:012d}` (params in Brax's format + the loop state), atomically."""
  from brax.training import checkpoint as brax_checkpoint

  root = Path(root).resolve()  # orbax wants an absolute path
  root.mkdir(parents=True, exist_ok=True)
  tmp = root / f".tmp-{step:012d}-{os.getpid()}"
  shutil.rmtree(tmp, ignore_errors=True)
  name = f"{step:012d}"
  params = jax.device_get(program.policy_params(state.training_state))
  brax_checkpoint.save(
    tmp, step, params, program.network_config(), f"{program.algo}_network_config.json"
  )
  staged = tmp / name
  leaves = jax.tree.leaves(state)
  with open(staged / LOOP_STATE, "wb") as f:
    np.savez(f, *[np.asarray(x) for x in leaves])
    f.flush()
    os.fsync(f.fileno())
  storage.write_json(
    staged / LOOP_META,
    {
      "step": step,
      "iteration": int(state.iteration),
      "algo": program.algo,
      "num_leaves": len(leaves),
      "meta": meta or {},
    },
  )
  final = root / name
  if final.exists():  # only when an older state was resumed on purpose: replace that checkpoint
    shutil.rmtree(final)
  os.replace(staged, final)
  shutil.rmtree(tmp, ignore_errors=True)
  for old in [root / f"{s:012d}" for s in resumable_steps(root)][:-LOOP_STATES_KEPT]:
    (old / LOOP_STATE).unlink(missing_ok=True)
  return final


def load_checkpoint(path: str | Path, program: Program) -> tuple[LoopState, dict[str, Any]]:
  """The loop state of checkpoint directory `path` and its metadata; checked against `program`."""
  path = Path(path)
  try:
    info = storage.read_json(path / LOOP_META)
  except (ValueError, UnicodeDecodeError):
    raise ValueError(
      f"{path / LOOP_META}: not a readable JSON file (truncated or empty?)"
    ) from None
  if not isinstance(info, dict) or not isinstance(info.get("meta"), dict):
    raise ValueError(f"{path / LOOP_META} is not a loop-state record")
  arrays = storage.read_npz(path / LOOP_STATE)
  try:
    leaves = [arrays[f"arr_{i}"] for i in range(len(arrays))]
  except KeyError:
    raise ValueError(f"{path / LOOP_STATE} is not a loop state (arrays {sorted(arrays)})") from None
  template = jax.eval_shape(program.init)
  expected, treedef = jax.tree.flatten(template)
  if info.get("algo") != program.algo or len(leaves) != len(expected):
    raise ValueError(
      f"checkpoint {path} holds a {info.get('algo')} state with {len(leaves)} arrays; this run "
      f"needs a {program.algo} state with {len(expected)}"
    )
  for i, (got, want) in enumerate(zip(leaves, expected)):
    if got.shape != want.shape or got.dtype != want.dtype:
      raise ValueError(
        f"checkpoint {path} does not match this run's config: array {i} is "
        f"{got.dtype}{list(got.shape)}, expected {want.dtype}{list(want.shape)}"
      )
  return jax.tree.unflatten(treedef, [jnp.asarray(x) for x in leaves]), info["meta"]
