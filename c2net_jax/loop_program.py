"""The pieces every resumable training loop shares: its whole state as one pytree (`LoopState`), the
jitted functions of one run (`Program`), and the Brax building blocks both PPO and SAC use (the
wrapped training env, the evaluator's unroll, the first key split)."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import flax
import jax
import jax.numpy as jnp

from c2net_jax.loop_options import PPOConfig, SACConfig

Metrics = dict[str, Any]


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


def assemble(
  algo: str,
  c: PPOConfig | SACConfig,
  environment: Any,
  network_factory: Callable[..., Any],
  make_policy: Callable[..., Any],
  parts: dict[str, Any],
) -> Program:
  """The `Program` of `algo` from its loop functions (`parts`: init, epoch, optionally start,
  policy_params, env_steps_per_epoch); epoch and start are jitted with their state donated, and the
  evaluator is Brax's."""
  start = parts.get("start")
  return Program(
    algo=algo,
    config=c,
    environment=environment,
    make_policy=make_policy,
    network_factory=network_factory,
    num_iterations=num_iterations(c),
    init=parts["init"],
    start=(lambda s: s) if start is None else jax.jit(start, donate_argnums=0),
    epoch=jax.jit(parts["epoch"], donate_argnums=0),
    eval_unroll=make_eval_unroll(environment, c, make_policy),
    policy_params=parts["policy_params"],
    env_steps_per_epoch=parts["env_steps_per_epoch"],
  )


def num_iterations(c: PPOConfig | SACConfig) -> int:
  """Training epochs: one per evaluation after the initial one, as Brax counts them."""
  return max(c.num_evals - 1, 1)


def strip_weak_type(tree: Any) -> Any:
  """As Brax's training loops do: strong dtypes, so jit traces once."""

  def f(leaf):
    leaf = jnp.asarray(leaf)
    return jnp.astype(leaf, leaf.dtype)

  return jax.tree.map(f, tree)


def initial_state(
  training_state: Any, env_state: Any, buffer_state: Any, key: jax.Array, eval_key: jax.Array
) -> LoopState:
  """The state before the first epoch, with strong dtypes and one buffer per leaf (SAC's
  target_q_params start as q_params, and a donated argument may not hold one buffer twice)."""
  state = LoopState(
    training_state=training_state,
    env_state=env_state,
    buffer_state=buffer_state,
    key=key,
    eval_key=eval_key,
    iteration=jnp.int32(0),
  )
  return jax.tree.map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype, copy=True), state)


def observation_normalizer(c: PPOConfig | SACConfig) -> Callable[[Any, Any], Any]:
  """Brax's running-statistics normaliser, or the identity when observations are not normalised."""
  from brax.training.acme import running_statistics

  return running_statistics.normalize if c.normalize_observations else (lambda x, y: x)


def wrap_env(environment: Any, config: PPOConfig | SACConfig):
  """The env as Brax trains on it (episode limit, action repeat, auto-reset, vmapped)."""
  from brax import envs as brax_envs

  return brax_envs.training.wrap(
    environment, episode_length=config.episode_length, action_repeat=config.action_repeat
  )


def make_eval_unroll(
  environment: Any, config: PPOConfig | SACConfig, make_policy: Callable[..., Any]
):
  """Brax's `acting.Evaluator` unroll as a pure function of (params, key)."""
  from brax import envs as brax_envs
  from brax.training import acting

  eval_env = brax_envs.training.EvalWrapper(wrap_env(environment, config))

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


def initial_keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Brax's first split of `key`: (global_key, local_key) of process 0."""
  global_key, local_key = jax.random.split(key)
  return global_key, jax.random.fold_in(local_key, 0)
