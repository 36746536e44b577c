"""SAC as Brax 0.14.2's `sac.train` runs it (`agents/sac/train.py`): a replay buffer prefilled with
the initial policy's actions, then per actor step `grad_updates_per_step` updates of alpha, the
twin critics and the actor, in one jitted epoch over a `LoopState` (the same math and key splitting)."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax

from c2net_jax.training import program as loop_program
from c2net_jax import mesh as mesh_lib
from c2net_jax.training.options import SACConfig
from c2net_jax.training.program import LoopState, Metrics, Program


def make_sac(environment: Any, c: SACConfig, mesh: Any = None) -> Program:
  """Brax `sac.train`'s loop (same math, same key splitting) as a `Program`; with a `mesh`, the
  envs and every sampled minibatch are split over its devices (the replay buffer is replicated)."""
  loop_program.check_mesh(c, mesh, c.batch_size)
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
  steps_per_epoch = -(
    -(c.num_timesteps - num_prefill_env_steps)
    // (loop_program.num_iterations(c) * env_steps_per_actor_step)
  )
  env = loop_program.wrap_env(environment, c)
  obs_size = env.observation_size
  action_size = env.action_size
  network_factory = functools.partial(
    sac_networks.make_sac_networks, hidden_layer_sizes=c.hidden_layer_sizes
  )
  network = network_factory(
    observation_size=obs_size,
    action_size=action_size,
    preprocess_observations_fn=loop_program.observation_normalizer(c),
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
    transitions = mesh_lib.shard_axis(mesh, transitions, 1)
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
    return loop_program.strip_weak_type(s)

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
    return loop_program.strip_weak_type(s), jax.tree.map(jnp.mean, metrics)

  def init() -> LoopState:
    rng, _ = jax.random.split(jax.random.PRNGKey(c.seed))  # Brax splits off a randomisation key
    global_key, local_key = loop_program.initial_keys(rng)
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
    return loop_program.initial_state(training_state, env_state, buffer_state, local_key, eval_key)

  return loop_program.assemble(
    "sac",
    c,
    environment,
    network_factory,
    make_policy,
    {
      "init": init,
      "start": start,
      "epoch": epoch,
      "policy_params": lambda ts: (ts.normalizer_params, ts.policy_params),
      "env_steps_per_epoch": steps_per_epoch * env_steps_per_actor_step,
    },
    mesh,
  )
