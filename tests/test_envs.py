"""Every registered env: jit(vmap) reset/step for 16 envs, shapes, finiteness, reward split, determinism.

One compiled function per env (reset + a 100-step random-action scan) keeps the MJX compile cost to
one trace per env for the whole module. The AzureLoong envs, the costliest MJX programs to compile on
a CPU, get the same checks in tests/test_azureloong.py on the session-shared compiled reset and step
that its other tests use.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

import envs

pytestmark = pytest.mark.mjx  # MJX programs: XLA's optimisations on (see conftest)
NUM_ENVS = 16  # the batch is vmapped either way; on a CPU, its run time grows with it
NUM_STEPS = 100
NAMES = [name for name in envs.names() if not name.startswith("azureloong")]


@functools.lru_cache(maxsize=None)
def _rollout_fn(name: str):
  env = envs.make(name)

  def rollout(key):
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, NUM_ENVS))

    def step(state, key):
      action = jax.random.uniform(key, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
      state = jax.vmap(env.step)(state, action)
      return state, (state.obs, state.reward, envs.reward_components(state), state.done)

    _, traj = jax.lax.scan(step, state, jax.random.split(k_act, NUM_STEPS))
    return state.obs, traj

  return env, jax.jit(rollout)


@functools.lru_cache(maxsize=None)
def _run(name: str, seed: int):
  env, fn = _rollout_fn(name)
  return jax.device_get(fn(jax.random.PRNGKey(seed)))


@pytest.mark.parametrize("name", NAMES)
def test_env_contract(name):
  env, _ = _rollout_fn(name)
  spec = env.spec
  obs0, (obs, reward, comps, done) = _run(name, 0)
  assert spec.name == name
  assert obs0.shape == (NUM_ENVS, spec.obs_size)
  assert obs.shape == (NUM_STEPS, NUM_ENVS, spec.obs_size)
  assert comps.shape == (NUM_STEPS, NUM_ENVS, spec.num_rewards)
  assert np.isfinite(obs).all() and np.isfinite(reward).all() and np.isfinite(comps).all()
  np.testing.assert_allclose(comps.sum(-1), reward, rtol=1e-5, atol=1e-5)
  assert env.action_size == spec.action_size
  assert set(np.unique(done)).issubset({0.0, 1.0})


@pytest.mark.parametrize("name", NAMES)
def test_env_deterministic(name):
  a = _run(name, 0)
  env, fn = _rollout_fn(name)
  b = jax.device_get(fn(jax.random.PRNGKey(0)))
  c = jax.device_get(fn(jax.random.PRNGKey(1)))
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)
  assert not np.array_equal(a[0], c[0]), "different keys should give different initial states"


def test_locomotion_runs_mujoco_physics():
  """hopper steps with MuJoCo's physics (the MJX backend), checked against MuJoCo's own C `mj_step` on
  the same model, state and controls; Brax's default "generalized" pipeline, a different simulator,
  misses by orders of magnitude more (about 1e-5 in qpos after one step)."""
  import mujoco

  env = envs.make("hopper")
  assert env.unwrapped.backend == "mjx" and env.spec.config["backend"] == "mjx"
  state = reset_state = jax.jit(env.reset)(jax.random.PRNGKey(0))
  step = jax.jit(env.step)
  model = env.unwrapped.sys.mj_model
  data = mujoco.MjData(model)
  n_frames = round(float(env.unwrapped.dt) / model.opt.timestep)  # physics steps per env step
  assert n_frames >= 1
  data.qpos[:], data.qvel[:] = (
    np.asarray(state.pipeline_state.qpos),
    np.asarray(state.pipeline_state.qvel),
  )
  for action in ([0.5, -0.3, 0.8], [-1.0, 0.2, 0.4], [0.1, 0.9, -0.7]):
    state = step(state, jax.numpy.asarray(action, jax.numpy.float32))
    data.ctrl[:] = action
    for _ in range(n_frames):
      mujoco.mj_step(model, data)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.qpos), data.qpos, atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.qvel), data.qvel, atol=1e-4)
  # A stepped state has the types of a reset one (Brax's own step returns `done` weakly typed), so
  # the jitted step above compiled once for both.
  avals = lambda s: [(x.dtype, x.shape, x.weak_type) for x in jax.tree.leaves(s)]  # noqa: E731
  assert avals(state) == avals(reset_state)


def test_backend_override_is_checked():
  assert envs.spec("hopper").config["backend"] == "mjx"
  # a policy or model from another physics backend is refused at load (EnvSpec.compatible_with)
  assert envs.spec("hopper", backend="generalized").compatible_with(envs.spec("hopper")) == [
    "backend: 'generalized' != 'mjx'"
  ]
  with pytest.raises(ValueError, match="unknown backend 'warp'; backends: mjx, generalized"):
    envs.make("hopper", backend="warp")


def test_unknown_env_lists_known():
  with pytest.raises(ValueError, match="known envs: .*hopper"):
    envs.make("nope")


def test_unknown_option_lists_known():
  with pytest.raises(ValueError, match="unknown option"):
    envs.make("causal_chain", bogus=1)
  with pytest.raises(ValueError, match="unknown option.*ctrl_cost_weight"):
    envs.make("hopper", ctrl_cost=1)


def test_spec_names_are_readable():
  spec = envs.spec("hopper")
  assert spec.state_names[:2] == ("torso_z", "torso_angle")
  assert "thigh_joint_vel" in spec.state_names and "torso_x_vel" in spec.state_names
  assert spec.action_names == ("thigh_joint_torque", "leg_joint_torque", "foot_joint_torque")
  assert spec.output_names[0] == "next_torso_z" and spec.output_names[-3:] == spec.reward_names
  assert len(envs.spec("humanoid").state_names) == 244


def test_spec_round_trip():
  spec = envs.spec("causal_chain")
  assert envs.EnvSpec.from_dict(spec.to_dict()) == spec


class TestCausalChainGroundTruth:
  """The exposed ground truth must be consistent with the transition itself."""

  @pytest.mark.parametrize("name", ["causal_chain", "causal_chain_nonlinear"])
  def test_intervention_on_non_parent_changes_nothing(self, name):
    env = envs.make(name)
    adj = env.true_adjacency()
    n_in = env.observation_size + env.action_size
    rng = np.random.default_rng(0)
    f = jax.jit(lambda x: env.mean_outputs(x[: env.observation_size], x[env.observation_size :]))
    for _ in range(20):
      x = rng.uniform(-1, 1, n_in).astype(np.float32)
      base = np.asarray(f(x))
      for j in range(n_in):
        x2 = x.copy()
        x2[j] += rng.uniform(0.3, 1.0)
        moved = np.abs(np.asarray(f(x2)) - base) > 1e-6
        assert not (moved & ~adj[j]).any(), f"input {j} moved an output it has no edge to"
        # every true edge can be seen moving under some intervention (checked in aggregate below)

  @pytest.mark.parametrize("name", ["causal_chain", "causal_chain_nonlinear"])
  def test_every_true_edge_is_active(self, name):
    env = envs.make(name)
    adj = env.true_adjacency()
    jac = jax.vmap(
      jax.jacfwd(lambda x: env.mean_outputs(x[: env.observation_size], x[env.observation_size :]))
    )
    xs = jax.random.uniform(jax.random.PRNGKey(0), (64, adj.shape[0]), minval=-1, maxval=1)
    active = (np.abs(np.asarray(jac(xs))) > 1e-6).any(axis=0).T  # [n_in, n_out]
    np.testing.assert_array_equal(active, adj)

  def test_action_influence_signs(self):
    env = envs.make("causal_chain")
    total = env.true_action_influence().sum(axis=1)
    roles = np.array(env.action_roles)
    assert (total[roles == "help"] > 0).all()
    assert (total[roles == "harm"] < 0).all()
    assert (total[roles == "idle"] == 0).all()


def test_a_tuple_option_read_back_from_json_builds_the_same_env():
  """config.json stores a tuple option as a list; the env and its cached spec take it as the tuple."""
  as_list = envs.spec("azureloong_forward", friction_range=[0.5, 1.5])
  assert as_list is envs.spec("azureloong_forward", friction_range=(0.5, 1.5))
  env = envs.make("azureloong_forward", friction_range=[0.5, 1.5])
  assert env.config.friction_range == (0.5, 1.5)
  hash(env.config)  # frozen and hashable, as jit's static arguments need
