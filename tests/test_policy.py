"""`load_policy`'s deterministic and stochastic policies and paired rollouts of the
stochastic one. The runs are untrained PPO and SAC networks for causal_chain written as Brax
checkpoints (no training, no MJX), read back through `load_policy` as a trained run would be."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax.evaluate import correct
from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout, run_arms
from c2net_jax.training.policy import load_policy, network_from_checkpoint


@pytest.fixture(scope="module", params=["ppo", "sac"])
def untrained_run(request, tmp_path_factory, write_untrained_run):
  return request.param, write_untrained_run(
    "causal_chain", request.param, tmp_path_factory.mktemp(request.param)
  )


def test_stochastic_policy_samples_with_its_key(untrained_run):
  algo, run = untrained_run
  policy_fn, params, spec = load_policy(run, policy_mode="stochastic")
  assert policy_fn.policy_mode == "stochastic"
  act = jax.jit(policy_fn)
  obs = jnp.linspace(-1, 1, spec.obs_size)
  a0, a0_again, a1 = (np.asarray(act(params, obs, jax.random.PRNGKey(k))) for k in (0, 0, 1))
  assert a0.shape == (spec.action_size,) and np.all(np.abs(a0) <= 1.0)
  np.testing.assert_array_equal(a0, a0_again)  # the same key: the same action
  assert np.all(a0 != a1), f"{algo}: different keys gave equal action dims {a0} {a1}"


def test_deterministic_policy_is_the_distributions_mode(untrained_run):
  """The deterministic action is Brax's mode, tanh(mean), whatever the key; it is also the median
  of the stochastic policy's samples (tanh is monotone, so the median of tanh(mean + std eps) is tanh(mean))."""
  algo, run = untrained_run
  det_fn, params, spec = load_policy(run)
  sto_fn, _, _ = load_policy(run, policy_mode="stochastic")
  assert det_fn.policy_mode == "deterministic"
  obs = jnp.linspace(-1, 1, spec.obs_size)
  det = np.asarray(jax.jit(det_fn)(params, obs, jax.random.PRNGKey(0)))
  np.testing.assert_array_equal(
    det, np.asarray(jax.jit(det_fn)(params, obs, jax.random.PRNGKey(1)))
  )
  network = network_from_checkpoint(run / "checkpoints" / f"{0:012d}", algo, spec)
  logits = network.policy_network.apply(params[0], params[1], obs)
  mode = np.asarray(network.parametric_action_distribution.mode(logits))
  np.testing.assert_allclose(det, mode, rtol=1e-6, atol=1e-6)
  samples = np.asarray(
    jax.jit(jax.vmap(sto_fn, in_axes=(None, None, 0)))(
      params, obs, jax.random.split(jax.random.PRNGKey(3), 4001)
    )
  )
  np.testing.assert_allclose(np.median(samples, axis=0), det, atol=0.05)
  assert (
    samples.std(axis=0).min() > 0.05
  )  # an untrained policy's std (~0.7 before tanh) is not small


def test_unknown_policy_mode_is_refused(untrained_run):
  _, run = untrained_run
  with pytest.raises(
    ValueError, match="unknown policy mode 'greedy'; policy modes: deterministic, stochastic"
  ):
    load_policy(run, policy_mode="greedy")
  with pytest.raises(ValueError, match="unknown policy mode"):
    EvalConfig(policy_mode="greedy")


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory, write_untrained_run):
  return write_untrained_run("causal_chain", "ppo", tmp_path_factory.mktemp("paired"))


def test_paired_arms_share_the_sampling_noise(ppo_run):
  """Under the stochastic policy, lambda = 0 arms give identical episodes, and at the first step every
  arm samples the same raw action (the shared key) and the correction is applied to that sample."""
  env = envs.make("causal_chain")
  spec = env.spec
  policy_fn, params, _ = load_policy(ppo_run, policy_mode="stochastic")
  W = np.asarray(env.true_action_influence(), np.float32)
  cfg = EvalConfig(num_envs=8, num_steps=50, policy_mode="stochastic")
  res, _ = run_arms(
    make_paired_rollout(env, policy_fn, spec, cfg),
    params,
    W,
    None,
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.2],
    jax.random.PRNGKey(0),
  )
  for key in ("returns", "mean_abs_raw", "mean_abs_action", "curve_reward_mean"):
    np.testing.assert_array_equal(res[key][0], res[key][1], err_msg=key)
  assert not np.allclose(res["returns"][0], res["returns"][2])  # the correction does act
  det_fn, _, _ = load_policy(ppo_run)
  det, _ = run_arms(
    make_paired_rollout(env, det_fn, spec, EvalConfig(num_envs=8, num_steps=50)),
    params,
    W,
    None,
    [0.0],
    [1.0],
    jax.random.PRNGKey(0),
  )
  assert not np.allclose(det["returns"][0], res["returns"][0])  # sampling changes the episodes

  # One step: the raw action of every arm is the sample drawn with env e's key at step 0.
  one = EvalConfig(num_envs=8, num_steps=1, policy_mode="stochastic")
  lam, tau = 1.0, 0.2
  res1, _ = run_arms(
    make_paired_rollout(env, policy_fn, spec, one),
    params,
    W,
    None,
    [0.0, lam],
    [1.0, tau],
    jax.random.PRNGKey(0),
  )
  k_reset, k_steps = jax.random.split(jax.random.PRNGKey(0))
  obs = jax.vmap(env.reset)(jax.random.split(k_reset, 8)).obs
  keys = jax.random.split(jax.random.split(k_steps, 1)[0], 8)
  raw = jax.vmap(lambda o, k: policy_fn(params, o, k))(obs, keys)
  mix = jnp.asarray(correct.reward_mix(spec, "total"))
  corrected = jax.vmap(
    lambda a: correct.correct_action(
      a,
      correct.causal_weight_vector(W, mix, a, "effect"),
      lam,
      tau,
      spec.action_low,
      spec.action_high,
    )
  )(raw)
  for arm in (0, 1):
    np.testing.assert_allclose(
      res1["mean_abs_raw"][arm], np.abs(np.asarray(raw)), rtol=1e-6, atol=1e-7
    )
  np.testing.assert_allclose(
    res1["mean_abs_action"][0], np.abs(np.asarray(raw)), rtol=1e-6, atol=1e-7
  )
  np.testing.assert_allclose(
    res1["mean_abs_action"][1], np.abs(np.asarray(corrected)), rtol=1e-5, atol=1e-6
  )
  assert not np.allclose(np.asarray(raw), np.asarray(corrected))


def test_rollout_refuses_a_policy_of_the_other_mode(ppo_run):
  env = envs.make("causal_chain")
  policy_fn, _, _ = load_policy(ppo_run, policy_mode="stochastic")
  with pytest.raises(
    ValueError, match="policy_fn is stochastic but the EvalConfig says policy_mode='deterministic'"
  ):
    make_paired_rollout(env, policy_fn, env.spec, EvalConfig(num_envs=4, num_steps=5))
