"""PPO as Brax 0.14.2's `ppo.train` runs it (`agents/ppo/train.py`): unrolls of the stochastic
policy over `num_envs` envs, GAE advantages and the clipped surrogate loss over minibatches, in one
jitted epoch over a `LoopState` (the same math and key splitting)."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from c2net_jax.training import program as loop_program
from c2net_jax import mesh as mesh_lib
from c2net_jax.training.options import PPOConfig
from c2net_jax.training.program import LoopState, Metrics, Program


def make_ppo(environment: Any, c: PPOConfig, mesh: Any = None) -> Program:
  """Brax `ppo.train`'s loop (same math, same key splitting) as a `Program`; with a `mesh`, the
  envs and every minibatch are split over its devices (gradients are means over the whole
  minibatch, so XLA averages them across devices)."""
  loop_program.check_mesh(c, mesh, c.batch_size)
  from brax.training import acting, gradients
  from brax.training import networks as brax_networks
  from brax.training import types as brax_types
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.ppo import losses as ppo_losses
  from brax.training.agents.ppo import networks as ppo_networks
  from brax.training.agents.ppo.train import TrainingState

  env_step_per_training_step = c.batch_size * c.unroll_length * c.num_minibatches * c.action_repeat
  steps_per_epoch = int(
    np.ceil(c.num_timesteps / (loop_program.num_iterations(c) * env_step_per_training_step))
  )
  env = loop_program.wrap_env(environment, c)
  obs_shape = (environment.observation_size,)
  network_factory = functools.partial(
    ppo_networks.make_ppo_networks,
    policy_hidden_layer_sizes=c.policy_hidden_layer_sizes,
    value_hidden_layer_sizes=c.value_hidden_layer_sizes,
    activation=brax_networks.ACTIVATION[c.activation],
    distribution_type=c.distribution_type,
    noise_std_type=c.noise_std_type,
    init_noise_std=float(c.init_noise_std),
  )
  network = network_factory(
    obs_shape,
    environment.action_size,
    preprocess_observations_fn=loop_program.observation_normalizer(c),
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
    data = mesh_lib.shard_axis(mesh, data, 0)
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
    return loop_program.strip_weak_type(s), jax.tree.map(jnp.mean, metrics)

  def init() -> LoopState:
    global_key, local_key = loop_program.initial_keys(jax.random.PRNGKey(c.seed))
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
    return loop_program.initial_state(training_state, env_state, (), local_key, eval_key)

  def redraw_envs(s: LoopState) -> LoopState:
    keys = jax.random.split(loop_program.redraw_key(s), c.num_envs)
    return s.replace(env_state=env.reset(mesh_lib.shard_axis(mesh, keys, 0)))

  return loop_program.assemble(
    "ppo",
    c,
    environment,
    network_factory,
    make_policy,
    {
      "init": init,
      "epoch": epoch,
      "redraw_envs": redraw_envs,
      "policy_params": lambda ts: (ts.normalizer_params, ts.params.policy, ts.params.value),
      "env_steps_per_epoch": steps_per_epoch * env_step_per_training_step,
    },
    mesh,
  )
