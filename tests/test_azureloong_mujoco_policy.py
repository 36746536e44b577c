"""The closed-loop MuJoCo C rollout of a policy (`envs.azureloong.mujoco_policy_rollout`) against
the MJX env: the observation built from MuJoCo's state, and the first steps under the same policy.

Uses the session-shared compiled `azureloong_forward` (`get_env`, at the batch size B of
tests/test_azureloong.py), so no further MJX program is compiled.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import azureloong as al

pytestmark = (
  pytest.mark.mjx
)  # the shared MJX step, compiled with XLA's optimisations (see conftest)
B, T, CHECKED = 32, 10, 4


def _policy():
  """A small fixed random linear policy: tanh(W obs + b), W ~ N(0, 0.02^2), b ~ N(0, 0.3^2)."""
  k_w, k_b = jax.random.split(jax.random.PRNGKey(11))
  w = 0.02 * jax.random.normal(k_w, (12, 173))
  b = 0.3 * jax.random.normal(k_b, (12,))
  return jax.jit(lambda obs: jnp.tanh(obs @ w.T + b))


@pytest.fixture(scope="module")
def rollouts(get_env):
  """The MJX env and the MuJoCo C rollout, closed loop under the same policy from the same resets:
  MJX (obs [T+1, B, 173], qpos [T+1, B, nq], actions [T, B, 12]) and CHECKED MuJoCo rollouts."""
  fwd = get_env("azureloong_forward")
  policy = _policy()
  state = fwd.reset(jax.random.split(jax.random.PRNGKey(4), B))
  s0 = state
  obs, qpos, acts = [np.asarray(state.obs)], [np.asarray(state.pipeline_state.qpos)], []
  for _ in range(T):
    a = policy(state.obs)
    state = fwd.step(state, a)
    acts.append(np.asarray(a))
    obs.append(np.asarray(state.obs))
    qpos.append(np.asarray(state.pipeline_state.qpos))
  mjx_out = tuple(np.stack(x) for x in (obs, qpos, acts))
  c = [
    al.mujoco_policy_rollout(
      fwd.env,
      policy,
      np.asarray(s0.pipeline_state.qpos[e], np.float64),
      np.asarray(s0.pipeline_state.qvel[e], np.float64),
      T,
    )
    for e in range(CHECKED)
  ]
  return fwd, mjx_out, c


def test_observation_from_mujoco_matches_mjx_at_reset_and_after_a_step(rollouts):
  """At reset the MuJoCo observation is the MJX one (both are float32 of the same state: measured
  equal). After one step of the same action from the same state (MuJoCo C in float64, MJX in
  float32), measured over the 4 envs: joint velocities and the angular velocity up to 1.3e-2 apart
  (an ankle roll), every other entry up to 2.3e-4 (a joint angle). The limits are about 4x those."""
  fwd, (obs, _, acts), c = rollouts
  names = fwd.spec.state_names
  vel = np.array(["_vel" in n or "ang_vel" in n for n in names])
  for e, r in enumerate(c):
    assert r.obs.shape == (T + 1, fwd.spec.obs_size) and not r.fallen
    np.testing.assert_allclose(r.obs[0], obs[0, e], rtol=0, atol=1e-5)
    np.testing.assert_allclose(r.actions[0], acts[0, e], rtol=0, atol=1e-5)
    np.testing.assert_allclose(r.obs[1, ~vel], obs[1, e, ~vel], rtol=0, atol=1e-3)
    np.testing.assert_allclose(r.obs[1, vel], obs[1, e, vel], rtol=0, atol=5e-2)
    # The bookkeeping: the gait phase of step 1, the last action, the history's first frame.
    assert r.obs[1, names.index("gait_phase")] == pytest.approx(fwd.spec.dt / 0.8, abs=1e-6)
    k = names.index("last_action_l_knee")
    np.testing.assert_allclose(r.obs[1, k], r.actions[0, 3], atol=1e-6)
    np.testing.assert_allclose(
      r.obs[2, names.index("hist1_l_knee_pos")], r.obs[1, k + 12], atol=1e-6
    )


def test_closed_loop_mujoco_agrees_with_mjx_over_the_first_steps(rollouts):
  """The same policy closed loop in both engines for T steps (0.2 s), each policy acting on its own
  engine's observations. Measured over the 4 envs, largest over the steps: base position 1.1e-4 m
  apart, joint angles 2.6e-3 rad, actions 1.0e-2. The limits are about 4x those."""
  fwd, (_, qpos, acts), c = rollouts
  for e, r in enumerate(c):
    assert r.qpos.shape == (T + 1, qpos.shape[-1]) and r.actions.shape == (T, 12)
    err = np.abs(qpos[:, e] - r.qpos)
    assert err[:, :3].max() < 5e-4, f"env {e}: base position {err[:, :3].max():.2e} m"
    assert err[:, 7:].max() < 1e-2, f"env {e}: joint angle {err[:, 7:].max():.2e} rad"
    assert np.abs(acts[:, e] - r.actions).max() < 4e-2, f"env {e}: action"
    # The controller is `mujoco_rollout`'s: replaying the actions open loop gives the same states.
    q, v = al.mujoco_rollout(fwd.env, r.qpos[0], r.qvel[0], r.actions)
    np.testing.assert_allclose(q, r.qpos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, r.qvel, rtol=0, atol=1e-9)
