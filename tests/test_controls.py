"""Placebo controls (`c2net_jax.controls`): the control weightings, that they run paired with the causal
arm in one call, that none is chosen on held-out seeds, and the verdict's rule. A linear policy on
causal_chain stands in for a trained one (no training, no MJX)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax import controls
from c2net_jax.evaluate import EvalConfig, SweepConfig, make_paired_rollout, sweep_and_select

SWEEP = SweepConfig(lams=(0.5, 1.0), taus=(0.5, 2.0))


def _policy(stochastic: bool):
  def policy_fn(params, obs, key):
    mean = jnp.tanh(obs @ params)
    return jnp.clip(mean + 0.3 * jax.random.normal(key, mean.shape), -1, 1) if stochastic else mean

  policy_fn.policy_mode = "stochastic" if stochastic else "deterministic"
  return policy_fn


@pytest.fixture(scope="module", params=[False, True], ids=["deterministic", "stochastic"])
def setup(request):
  env = envs.make("causal_chain")
  spec = env.spec
  params = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (spec.obs_size, spec.action_size))
  mode = "stochastic" if request.param else "deterministic"
  rollout = make_paired_rollout(
    env, _policy(request.param), spec, EvalConfig(num_envs=8, num_steps=40, policy_mode=mode)
  )
  W = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (spec.action_size, spec.num_rewards)))
  return env, spec, params, rollout, W


def test_control_weightings():
  W = np.arange(12, dtype=np.float32).reshape(4, 3) - 5
  ctl = dict(controls.control_weights(W))
  perms = [k for k in ctl if k.startswith("permuted-")]
  assert len(perms) == math.factorial(4) - 1 and "permuted-0123" not in ctl
  assert all(
    sorted(map(tuple, ctl[k])) == sorted(map(tuple, W)) for k in perms
  )  # the same rows, reordered
  np.testing.assert_array_equal(ctl["negated"], -W)
  assert {"random-0", "random-1"} <= set(ctl)
  big = controls.control_weights(
    np.random.default_rng(0).normal(size=(7, 2)), num_permutations=5, num_random=1
  )
  assert len([k for k, _ in big if k.startswith("permuted-")]) == 5 and len(big) == 7


def test_identity_control_reproduces_the_causal_arm_bit_for_bit(setup):
  """A control whose W' is W itself runs the same episodes as the causal arm: same initial states, same
  policy noise, same correction (in both policy modes)."""
  env, spec, params, rollout, W = setup
  res = controls.sweep_with_controls(
    rollout, spec, params, W, SWEEP, [("identity", W), ("negated", -W)]
  )
  causal, same = res["causal"], res["controls"]["identity"]
  assert [g["heldout_mean"] for g in same["grid"]] == [g["heldout_mean"] for g in causal["grid"]]
  assert [g["val_mean"] for g in same["grid"]] == [g["val_mean"] for g in causal["grid"]]
  assert same["heldout"]["return"] == causal["heldout"]["return"]
  assert res["causal_vs_control"]["identity"]["diff_mean"] == 0.0
  # The causal weighting's result is the plain sweep's (to float tolerance: the call has more arms).
  plain = sweep_and_select(rollout, spec, params, W, None, SWEEP)
  np.testing.assert_allclose(
    [g["heldout_mean"] for g in causal["grid"]],
    [g["heldout_mean"] for g in plain["grid"]],
    rtol=1e-5,
  )
  assert causal["chosen"] == plain["chosen"] and res["timing"]["arms"] == 1 + 3 * 4


def test_no_control_is_chosen_on_heldout_seeds(setup):
  """Choices depend on the validation results only: other held-out results change no choice."""
  env, spec, params, rollout, W = setup
  labels = ["causal", "negated", "random-0"]
  K = 1 + 3 * 4
  rng = np.random.default_rng(0)

  def fake(offset):
    return {
      "returns": rng.normal(100 + offset, 10, (K, 8, spec.num_rewards)),
      "window_returns": rng.normal(0, 1, (K, 8, 1)),
      "length": np.full((K, 8), 40.0),
      "fell": np.zeros((K, 8), bool),
      "mean_gain": np.ones((K, 8, spec.action_size)),
      "mean_abs_raw": np.ones((K, 8, spec.action_size)),
      "mean_abs_action": np.ones((K, 8, spec.action_size)),
      "entropy_change": np.zeros((K, 8)),
      **{
        k: np.zeros((K, 40))
        for k in ("curve_reward_mean", "curve_reward_std", "curve_alive", "curve_forward")
      },
    }

  val = fake(0)
  a = controls.choose_and_report(val, fake(0), spec, SWEEP, rollout, labels)
  b = controls.choose_and_report(val, fake(50), spec, SWEEP, rollout, labels)
  for label in labels:
    pick = lambda r: r["causal"] if label == "causal" else r["controls"][label]  # noqa: E731
    assert (
      pick(a)["chosen"] == pick(b)["chosen"] and pick(a)["heldout_arm"] == pick(b)["heldout_arm"]
    )
    assert pick(a)["heldout"]["return"] != pick(b)["heldout"]["return"]


def _result(helps: bool, lo: float):
  return {
    "chosen": {"correction_helps_on_validation": helps},
    "heldout": {"return": {"diff_ci": (lo, lo + 1)}},
  }


def test_verdict_rule():
  beats = {
    "negated": {"diff_mean": 2.0, "diff_ci": (1.0, 3.0)},
    "random-0": {"diff_mean": 5.0, "diff_ci": (4.0, 6.0)},
  }
  v = controls.verdict(_result(True, 1.0), beats, {k: _result(False, 0) for k in beats})
  assert (
    v["attributable"]
    and v["strongest_control"] == "negated"
    and "beats every one of 2 controls" in v["sentence"]
  )
  matched = {**beats, "negated": {"diff_mean": -1.0, "diff_ci": (-2.0, 0.5)}}
  v = controls.verdict(_result(True, 1.0), matched, {k: _result(True, 0) for k in matched})
  assert (
    not v["attributable"] and v["matched"] == ["negated"] and "Not attributable" in v["sentence"]
  )
  v = controls.verdict(_result(False, 1.0), beats, {k: _result(False, 0) for k in beats})
  assert not v["attributable"] and "no gain to attribute" in v["sentence"]
  with pytest.raises(ValueError, match="distinct"):
    controls.sweep_with_controls(
      None, None, None, np.zeros((2, 2)), SWEEP, [("causal", np.zeros((2, 2)))]
    )
