"""Our hopper and walker2d against Gymnasium's own Hopper-v4 / Walker2d-v4: the same observation of the
same MuJoCo state, dt, episode length and reset noise; and a policy scored in Gymnasium's env."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax.evaluate.gym import gymnasium_env, gymnasium_returns

pytest.importorskip("gymnasium")


@pytest.mark.mjx
@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_observation_layout_matches_gymnasium(name):
  env = envs.make(name)
  state = jax.jit(env.reset)(jax.random.PRNGKey(3))
  gym = gymnasium_env(name)
  gym.reset(seed=0)
  u = gym.unwrapped
  qpos, qvel = (
    np.asarray(state.pipeline_state.qpos, np.float64),
    np.asarray(state.pipeline_state.qvel, np.float64),
  )
  # The two models place the root differently (Brax's rootz counts from the torso's start height,
  # Gymnasium's slide joint has ref=1.25), so a state maps through each model's initial qpos.
  qpos0 = np.asarray(env.unwrapped.sys.mj_model.qpos0)
  u.set_state(qpos - qpos0 + u.init_qpos, qvel)
  np.testing.assert_allclose(u._get_obs(), np.asarray(state.obs), rtol=1e-6, atol=1e-6)
  assert (
    u.dt == pytest.approx(env.spec.dt) and gym.spec.max_episode_steps == env.spec.episode_length
  )
  assert u._reset_noise_scale == pytest.approx(env.unwrapped._reset_noise_scale)
  gym.close()


def test_gymnasium_returns_of_a_policy(tmp_path, write_untrained_run):
  run = write_untrained_run("hopper", "ppo", tmp_path)
  r = gymnasium_returns(run, episodes=3, seed=5)
  assert r["env"] == "Hopper-v4" and r["episodes"] == 3 and len(r["returns"]) == 3
  assert np.isfinite(r["returns"]).all() and 1 <= r["episode_length_mean"] <= 1000
  assert (
    gymnasium_returns(run, episodes=3, seed=5)["returns"] == r["returns"]
  )  # seeded resets: repeatable
  with pytest.raises(ValueError, match="no Gymnasium twin for 'humanoid'"):
    gymnasium_env("humanoid")


@pytest.mark.mjx
def test_gymnasium_model_steps_like_gymnasium():
  """hopper with model="gymnasium" (Gymnasium's model file on MJX) follows Gymnasium's own Hopper-v4
  from the same state under the same actions; the default (Brax's model file) does not."""
  env = envs.make("hopper", model="gymnasium")
  assert env.spec.config["model"] == "gymnasium" and envs.spec("hopper").config["model"] == "brax"
  assert (
    env.unwrapped.sys.mj_model.opt.integrator == 1
  )  # RK4, as Gymnasium's model; Brax's is Euler (0)
  state = jax.jit(env.reset)(jax.random.PRNGKey(0))
  step = jax.jit(env.step)
  gym = gymnasium_env("hopper")
  gym.reset(seed=0)
  gym.unwrapped.set_state(
    np.asarray(state.pipeline_state.qpos, np.float64),
    np.asarray(state.pipeline_state.qvel, np.float64),
  )
  rng = np.random.default_rng(0)
  for _ in range(10):
    action = rng.uniform(-1, 1, 3)
    state = step(state, jnp.asarray(action, jnp.float32))
    obs, reward, terminated, _, _ = gym.step(action)
    np.testing.assert_allclose(np.asarray(state.obs), obs, atol=1e-4)
    assert float(state.reward) == pytest.approx(reward, abs=2e-3) and bool(state.done) == terminated
  with pytest.raises(ValueError, match="humanoid: unknown model 'gymnasium'; models: brax"):
    envs.make("humanoid", model="gymnasium")
