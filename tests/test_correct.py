"""Properties of the C2-Net correction, and the fused paired rollout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from brax.envs.base import Wrapper
from c2net_jax.evaluate import correct
from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout, run_arms
from c2net_jax.evaluate.sweep import SweepConfig, summarize, sweep_and_select, sweep_snapshots
from c2net_jax.ncm.evaluation import LinearSCM, fit_linear_scm, linear_rmse

# XLA flushes subnormals to zero on CPU, so they are excluded (policies never emit them).
floats = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False, width=32)
dims = st.integers(1, 12)


@st.composite
def case(draw):
  d = draw(dims)
  a = np.asarray(draw(st.lists(floats, min_size=d, max_size=d)), np.float32)
  c = np.asarray(
    draw(st.lists(st.floats(-20, 20, allow_subnormal=False, width=32), min_size=d, max_size=d)),
    np.float32,
  )
  lam = draw(st.floats(0.0, 1.0))
  tau = draw(st.floats(0.01, 10.0))
  return a, c, lam, tau


@settings(max_examples=200, deadline=None)
@given(case())
def test_lambda_zero_is_identity(x):
  a, c, _, tau = x
  np.testing.assert_array_equal(np.asarray(correct.correct_action(a, c, 0.0, tau)), a)


@settings(max_examples=200, deadline=None)
@given(case(), st.floats(-5, 5))
def test_uniform_weights_are_identity(x, value):
  a, _, lam, tau = x
  c = np.full_like(a, value)
  np.testing.assert_allclose(
    np.asarray(correct.correct_action(a, c, lam, tau)), a, rtol=1e-5, atol=1e-6
  )
  np.testing.assert_allclose(
    np.asarray(correct.correct_action(a, c, lam, tau, variant="additive")), a, atol=1e-6
  )


@settings(max_examples=200, deadline=None)
@given(case(), st.sampled_from(["gain", "additive"]))
def test_outputs_within_bounds(x, variant):
  a, c, lam, tau = x
  out = np.asarray(correct.correct_action(a * 3, c, lam, tau, -0.5, 0.7, variant=variant))
  assert (out >= -0.5).all() and (out <= 0.7).all()


@settings(max_examples=100, deadline=None)
@given(case())
def test_gains_mean_one_and_sign_kept(x):
  a, c, lam, tau = x
  g = np.asarray(correct.action_gains(jnp.asarray(c), lam, tau))
  assert abs(g.mean() - 1.0) < 1e-4
  assert (g >= 0).all()
  out = np.asarray(correct.correct_action(a, c, lam, tau))
  assert (np.sign(out) * np.sign(a) >= 0).all()


def test_aligned_weighting_flips_with_action_sign():
  W = np.array([[1.0], [-1.0]], np.float32)
  c = correct.causal_weight_vector(W, np.ones(1), np.array([-0.5, 0.5]), "aligned")
  np.testing.assert_array_equal(np.asarray(c), [-1.0, -1.0])


def test_gain_weighting_improves_the_predicted_return_to_first_order():
  """With c_i = a_i dR/da_i ("gain"), the first-order change of the predicted return under the
  correction, sum_i (a'_i - a_i) dR/da_i, is >= 0 for every action, gradient, lambda and tau, and it
  is the derivative of R(a') in lambda at lambda = 0 (checked by finite differences on a quadratic R)."""
  rng = np.random.default_rng(0)
  for _ in range(200):
    d = int(rng.integers(2, 8))
    a = rng.uniform(-1, 1, d).astype(np.float32)
    grad = rng.normal(size=d).astype(np.float32)
    lam, tau = float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.1, 5.0))
    c = correct.causal_weight_vector(grad[:, None], np.ones(1, np.float32), a, "gain")
    np.testing.assert_allclose(np.asarray(c), a * grad, rtol=1e-6)
    gains = np.asarray(correct.action_gains(jnp.asarray(c), lam, tau))
    assert float(np.sum((gains - 1.0) * a * grad)) >= -1e-6
  # The first-order effect is the slope of the predicted return along lambda (no clipping here).
  a = np.array([0.3, -0.6, 0.2], np.float32)
  grad = np.array([1.0, 0.5, -2.0], np.float32)
  R = lambda x: float(grad @ x - 0.1 * x @ x)  # noqa: E731
  dR = grad - 0.2 * a
  c = np.asarray(correct.causal_weight_vector(dR[:, None], np.ones(1, np.float32), a, "gain"))
  eps = 1e-3
  slope = (R(np.asarray(correct.correct_action(a, c, eps, 1.0))) - R(a)) / eps
  w = np.exp(c) / np.exp(c).sum()
  assert slope > 0 and abs(slope - float(np.sum((3 * w - 1) * a * dR))) < 1e-3


def test_bad_config_is_clear():
  with pytest.raises(ValueError, match="lambda must be in"):
    correct.CorrectionConfig(lam=2.0)
  with pytest.raises(ValueError, match="unknown correction mode"):
    correct.CorrectionConfig(mode="bogus")
  with pytest.raises(ValueError, match="components: progress, drift"):
    correct.reward_mix(envs.spec("causal_chain"), "nope")


def _timid_policy(spec):
  """An under-trained policy: the same small push on every action dimension."""
  return lambda params, obs, key: jnp.full((spec.action_size,), 0.3) + 0.0 * obs[0]


def test_mode_none_matches_plain_rollout():
  env = envs.make("causal_chain")
  spec = env.spec

  def rng_policy(params, obs, key):
    return jnp.tanh(params @ obs) + 0.1 * jax.random.normal(key, (spec.action_size,))

  params = jax.random.normal(jax.random.PRNGKey(3), (spec.action_size, spec.obs_size))
  cfg = EvalConfig(num_envs=8, num_steps=50, mode="none")
  rollout = make_paired_rollout(env, rng_policy, spec, cfg)
  res, _ = run_arms(rollout, params, np.zeros((4, 2)), None, [0.0], [1.0], jax.random.PRNGKey(0))

  # The same episodes written the plain way: reset, then policy -> env.step, with the same keys.
  k_reset, k_steps = jax.random.split(jax.random.PRNGKey(0))
  state = jax.vmap(env.reset)(jax.random.split(k_reset, 8))
  total = np.zeros((8, 2), np.float32)
  for key_t in jax.random.split(k_steps, 50):
    keys = jax.random.split(key_t, 8)
    action = jax.vmap(lambda o, k: rng_policy(params, o, k))(state.obs, keys)
    state = jax.vmap(env.step)(state, action)
    total += np.asarray(envs.reward_components(state))
  np.testing.assert_allclose(res["returns"][0], total, rtol=1e-5, atol=1e-4)


def _uniform_policy(spec):
  """A policy drawing each action uniformly from [-1, 1]."""
  return lambda params, obs, key: jax.random.uniform(
    key, (spec.action_size,), minval=-1.0, maxval=1.0
  )


def _uncorrected_arm(env, policy, cfg, state_model, key):
  """The host results of one uncorrected arm (lambda 0) of `policy`, scoring `state_model` along it."""
  rollout = make_paired_rollout(env, policy, env.spec, cfg, state_model=state_model)
  res, _ = run_arms(rollout, None, np.zeros((4, 2)), None, [0.0], [1.0], key)
  return res


def test_state_model_error_is_scored_along_each_arm():
  """The rollout's state-prediction error equals the one computed step by step from the same episodes."""
  env = envs.make("causal_chain")
  spec = env.spec
  n_in, n_out = spec.obs_size + spec.action_size, spec.obs_size + spec.num_rewards
  scm = LinearSCM(
    coef=np.asarray(jax.random.normal(jax.random.PRNGKey(1), (1 + n_in, n_out))) * 0.3,
    scale=np.ones(n_out),
    n_state=spec.obs_size,
    edges=n_in * n_out,
  )
  policy = _uniform_policy(spec)
  cfg = EvalConfig(num_envs=8, num_steps=30, mode="none")
  res = _uncorrected_arm(env, policy, cfg, scm, jax.random.PRNGKey(0))
  k_reset, k_steps = jax.random.split(jax.random.PRNGKey(0))
  state = jax.vmap(env.reset)(jax.random.split(k_reset, 8))
  sq = np.zeros(n_out)
  for key_t in jax.random.split(k_steps, 30):
    action = jax.vmap(lambda o, k: policy(None, o, k))(state.obs, jax.random.split(key_t, 8))
    nxt = jax.vmap(env.step)(state, action)
    y = np.concatenate([np.asarray(nxt.obs), np.asarray(envs.reward_components(nxt))], axis=1)
    sq += (
      (scm.predict(np.concatenate([np.asarray(state.obs), np.asarray(action)], axis=1)) - y) ** 2
    ).sum(0)
    state = nxt
  np.testing.assert_allclose(res["state_model_sq_error"][0], sq / (8 * 30), rtol=1e-4)
  with pytest.raises(ValueError, match="state_model has coefficients"):
    make_paired_rollout(
      env, policy, spec, cfg, state_model=LinearSCM(np.zeros((3, 3)), np.ones(3), 1, 0)
    )


def test_state_prediction_of_the_true_graph_on_fresh_trajectories(chain_data):
  """The linear SCM of causal_chain's true graph, fitted on random-policy data, predicts fresh
  random-policy episodes as well as the data's held-out split (NRMSE within 0.05), and far better
  than predicting the mean (NRMSE ~1)."""
  env = envs.make("causal_chain")
  spec = env.spec
  train, test = chain_data.split(0.2, seed=0)
  true_scm = fit_linear_scm(train, env.true_adjacency(), spec.obs_size)
  mean_scm = fit_linear_scm(train, np.zeros_like(env.true_adjacency()), spec.obs_size)
  held_out = linear_rmse(train, test, env.true_adjacency(), spec.obs_size)
  policy = _uniform_policy(spec)
  cfg = EvalConfig(num_envs=64, num_steps=200, mode="none")
  out = {}
  for name, scm in (("true", true_scm), ("mean", mean_scm)):
    res = _uncorrected_arm(env, policy, cfg, scm, jax.random.PRNGKey(5))
    out[name] = summarize(res, spec, 0, 0, (200,), scm)["state_prediction"]["baseline"]
  assert abs(out["true"]["nrmse_state"] - held_out["nrmse_state"]) < 0.05, (out, held_out)
  assert out["true"]["nrmse_state"] < 0.5 * out["mean"]["nrmse_state"]
  assert 0.8 < out["mean"]["nrmse_state"] < 1.3


class _DivergesAfterDone(Wrapper):
  """causal_chain that terminates at step 5 and then returns NaN, as diverged physics would."""

  def step(self, state, action):
    nxt = self.env.step(state, action)
    t = nxt.info.get("t", jnp.zeros(())) + 1.0
    comps = jnp.where(t > 5, jnp.nan, nxt.info[envs.REWARD_COMPONENTS])
    info = {**nxt.info, "t": t, envs.REWARD_COMPONENTS: comps}
    return nxt.replace(
      obs=jnp.where(t > 5, jnp.nan, nxt.obs), done=jnp.where(t >= 5, 1.0, 0.0), info=info
    )

  def reset(self, key):
    state = self.env.reset(key)
    return state.replace(info={**state.info, "t": jnp.zeros(())})


def test_terminated_envs_that_diverge_do_not_poison_the_statistics():
  env = envs.make("causal_chain")
  wrapped = _DivergesAfterDone(env)
  policy = lambda params, obs, key: jnp.tanh(obs[: env.spec.action_size])  # noqa: E731
  cfg = EvalConfig(num_envs=4, num_steps=12, mode="precomputed")
  res, _ = run_arms(
    make_paired_rollout(wrapped, policy, env.spec, cfg),
    None,
    np.ones((4, 2)),
    None,
    [0.0, 0.5],
    [1.0, 1.0],
    jax.random.PRNGKey(0),
  )
  for key in ("returns", "mean_abs_raw", "mean_abs_action", "mean_gain", "entropy_change"):
    assert np.isfinite(res[key]).all(), key
  np.testing.assert_array_equal(res["length"], 5.0)
  assert res["fell"].all()


def test_correction_helps_on_causal_chain():
  """Up-weighting helpful and down-weighting harmful actions must raise the return of a timid policy."""
  env = envs.make("causal_chain")
  spec = env.spec
  W = env.true_action_influence()
  rollout = make_paired_rollout(
    env, _timid_policy(spec), spec, EvalConfig(num_envs=64, num_steps=100)
  )
  res, timing = run_arms(rollout, None, W, None, [0.0, 0.5], [1.0, 0.2], jax.random.PRNGKey(0))
  s = summarize(res, spec, 0, 1, rollout.windows)
  assert s["return"]["diff_mean"] > 0
  assert s["return"]["paired_p"] < 1e-6 and s["return"]["welch_p"] < 1e-6
  gains = s["actions"]["mean_gain"]
  assert gains["help_0"] > 1 and gains["harm_0"] < 1
  # Arms are paired: lambda = 0 reproduces the uncorrected arm of any other call with the same key.
  res2, _ = run_arms(rollout, None, W, None, [0.0, 1.0], [1.0, 1.0], jax.random.PRNGKey(0))
  np.testing.assert_array_equal(res["returns"][0], res2["returns"][0])


def test_arms_run_in_groups_match_one_call_and_a_killed_sweep_resumes_from_its_groups(tmp_path):
  """`run_arms(arm_chunk=...)` gives every arm's episodes as one call does (to float rounding), per-arm
  weightings included; with `cache`, a second call reads the groups the first wrote and runs none."""
  env = envs.make("causal_chain")
  spec = env.spec
  rollout = make_paired_rollout(
    env, _timid_policy(spec), spec, EvalConfig(num_envs=16, num_steps=40)
  )
  W = env.true_action_influence()
  per_arm = np.stack([W * s for s in (0.0, 1.0, -1.0, 0.5, 2.0)])  # [K, action, reward]
  lams, taus = [0.0, 0.5, 0.5, 1.0, 0.25], [1.0, 0.2, 1.0, 2.0, 0.5]
  key = jax.random.PRNGKey(3)
  whole, _ = run_arms(rollout, None, per_arm, None, lams, taus, key)
  grouped, timing = run_arms(
    rollout, None, per_arm, None, lams, taus, key, arm_chunk=2, cache=tmp_path
  )
  assert sorted(p.name for p in tmp_path.iterdir()) == [
    "arms-0000-0002.npz",
    "arms-0002-0004.npz",
    "arms-0004-0005.npz",  # the last group, padded to 2 arms when run, keeps its own arm
  ]
  assert set(grouped) == set(whole) and "arms_reused" not in timing
  for k in whole:
    assert grouped[k].shape == whole[k].shape, k
    np.testing.assert_allclose(grouped[k], whole[k], rtol=1e-5, atol=1e-5, err_msg=k)
  assert not np.allclose(whole["returns"][1], whole["returns"][2])  # the arms do differ

  class NoRun:  # a resumed call with every group on disk compiles and runs nothing
    num_steps = rollout.num_steps

    def lower(self, *a):
      raise AssertionError("a cached group was run again")

  again, timing = run_arms(
    NoRun(), None, per_arm, None, lams, taus, key, arm_chunk=2, cache=tmp_path
  )
  assert timing["arms_reused"] == 5
  for k in whole:
    np.testing.assert_array_equal(again[k], grouped[k])


def test_arm_groups_follow_the_arm_axis_of_stacked_policies():
  """Over stacked policies (`over_policies`, results [P, K, ...]) the arms are grouped, unpadded
  and joined on axis 1, not on the policies' axis."""

  class Stacked:  # returns [P=3, K] arrays that name each (policy, arm)
    arm_axis = 1

    def lower(self, params, W, ncm_params, lams, taus, key):
      class Compiled:
        def compile(self):
          return lambda *a: {
            "length": np.ones((3, len(a[3]))),
            "returns": np.arange(3)[:, None] * 100 + np.asarray(a[3])[None, :] * 10,
          }

      return Compiled()

  lams = [0.0, 1.0, 2.0, 3.0, 4.0]
  whole, _ = run_arms(Stacked(), None, np.zeros((2, 1)), None, lams, lams, None)
  grouped, _ = run_arms(Stacked(), None, np.zeros((2, 1)), None, lams, lams, None, arm_chunk=2)
  assert whole["returns"].shape == grouped["returns"].shape == (3, 5)
  np.testing.assert_array_equal(grouped["returns"], whole["returns"])


def test_sweep_selects_on_validation_and_reports_heldout():
  env = envs.make("causal_chain")
  spec = env.spec
  rollout = make_paired_rollout(
    env, _timid_policy(spec), spec, EvalConfig(num_envs=16, num_steps=60)
  )
  heard = []
  out = sweep_and_select(
    rollout,
    spec,
    None,
    env.true_action_influence(),
    None,
    SweepConfig(lams=(0.5, 1.0), taus=(0.2, 5.0)),
    progress_fn=lambda event, info: heard.append((event, info)),
  )
  # One progress event per seed set, in order, with the timing the result records.
  assert [e for e, _ in heard] == ["validation_done", "heldout_done"]
  assert heard[1][1] == {"seeds": "held-out", "arms": 5, **out["timing"]["heldout"]}
  assert out["chosen"]["correction_helps_on_validation"]
  assert out["chosen"]["lam"] > 0
  assert out["heldout"]["return"]["diff_mean"] > 0
  assert len(out["grid"]) == 5 and all("heldout_mean" in g for g in out["grid"])
  # A harmful weight matrix (signs flipped) must lead to lambda = 0 being chosen.
  bad = sweep_and_select(
    rollout,
    spec,
    None,
    -env.true_action_influence(),
    None,
    SweepConfig(lams=(0.5, 1.0), taus=(0.2, 5.0)),
  )
  assert not bad["chosen"]["correction_helps_on_validation"] and bad["chosen"]["lam"] == 0.0
  assert bad["heldout_arm"]["is_chosen"] is False


def test_snapshot_sweep_equals_separate_sweeps():
  """Policies of one network (here: push strengths, as an under-converged and a trained snapshot might
  differ) swept in one vmapped call give each policy exactly its own `sweep_and_select` result."""
  env = envs.make("causal_chain")
  spec = env.spec
  policy = lambda params, obs, key: params["push"] * jnp.ones((spec.action_size,)) + 0.0 * obs[0]  # noqa: E731
  rollout = make_paired_rollout(env, policy, spec, EvalConfig(num_envs=16, num_steps=60))
  sweep = SweepConfig(lams=(0.5, 1.0), taus=(0.2, 5.0))
  snaps = [{"push": jnp.float32(0.1)}, {"push": jnp.float32(0.3)}, {"push": jnp.float32(0.8)}]
  out = sweep_snapshots(
    rollout, spec, snaps, ["0.1", "0.5", "latest"], env.true_action_influence(), None, sweep
  )
  assert [s["label"] for s in out["snapshots"]] == ["0.1", "0.5", "latest"]
  assert (
    out["timing"]["heldout"]["env_steps"] == 3 * 5 * 16 * 60
  )  # 3 policies x 5 arms x 16 envs, no falls
  means = []
  for snap, params in zip(out["snapshots"], snaps):
    alone = sweep_and_select(rollout, spec, params, env.true_action_influence(), None, sweep)
    assert snap["chosen"] == alone["chosen"] and snap["heldout_arm"] == alone["heldout_arm"]
    for g_snap, g_alone in zip(snap["grid"], alone["grid"]):
      assert g_snap["val_mean"] == pytest.approx(g_alone["val_mean"], rel=1e-5)
      assert g_snap["heldout_mean"] == pytest.approx(g_alone["heldout_mean"], rel=1e-5)
    assert snap["heldout"]["return"]["treated_mean"] == pytest.approx(
      alone["heldout"]["return"]["treated_mean"], rel=1e-5
    )
    means.append(snap["heldout"]["return"]["baseline_mean"])
  assert len(set(np.round(means, 3))) == 3  # the policies really differ
  with pytest.raises(ValueError, match="other parameters"):
    sweep_snapshots(
      rollout,
      spec,
      [snaps[0], {"push": jnp.zeros(2)}],
      ["a", "b"],
      env.true_action_influence(),
      None,
      sweep,
    )
  with pytest.raises(ValueError, match="one label per policy"):
    sweep_snapshots(rollout, spec, snaps, ["a"], env.true_action_influence(), None, sweep)


def test_state_refresh_holds_the_weights_between_refreshes():
  """`state_refresh`: a state-independent W gives the per-step result exactly; an obs-dependent W is
  held between refreshes (so the result differs), and a refresh of 1 is the per-step path itself."""
  env = envs.make("causal_chain")
  spec = env.spec
  W = jnp.asarray(env.true_action_influence(), jnp.float32)
  const = lambda params, obs, m: W @ m  # noqa: E731
  moving = lambda params, obs, m: W @ m * (1.0 + jnp.tanh(obs[: W.shape[0]]))  # noqa: E731
  policy = _timid_policy(spec)

  def returns(vector_fn, refresh):
    cfg = EvalConfig(num_envs=8, num_steps=40, mode="state", state_refresh=refresh)
    rollout = make_paired_rollout(env, policy, spec, cfg, weight_vector_fn=vector_fn)
    res, _ = run_arms(rollout, None, W, None, [0.0, 1.0], [1.0, 0.3], jax.random.PRNGKey(1))
    return res["returns"]

  np.testing.assert_allclose(returns(const, 5), returns(const, 1), rtol=1e-6, atol=1e-6)
  per_step, held = returns(moving, 1), returns(moving, 7)
  np.testing.assert_array_equal(per_step[0], held[0])  # lambda = 0 is untouched
  assert not np.allclose(per_step[1], held[1])
  with pytest.raises(ValueError, match="state_refresh"):
    EvalConfig(mode="state", state_refresh=0)
