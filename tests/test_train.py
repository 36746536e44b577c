"""Brax PPO and SAC baselines on causal_chain: they learn, checkpoints load, a wrong env is refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax import io
from c2net_jax.train import TrainConfig, load_policy, train_baseline


@pytest.fixture(scope="module", params=["ppo", "sac"])
def run(request, tmp_path_factory):
  algo = request.param
  budget = {"ppo": 60_000, "sac": 12_000}[algo]
  out = train_baseline(TrainConfig(env="causal_chain", algo=algo, num_evals=4, overrides={"num_timesteps": budget}),
                       tmp_path_factory.mktemp(algo) / "run")
  return algo, out


def test_baseline_improves(run):
  algo, out = run
  r = io.read_json(out / "run.json")
  first, last = r["eval_curve"][0][1], r["eval_curve"][-1][1]
  assert last > first + 100, f"{algo}: eval return {first:.1f} -> {last:.1f}"
  assert set(r["snapshots"]) == {"0.1", "0.25", "0.5"}


def test_load_policy_is_pure_and_matches_spec(run):
  _, out = run
  policy_fn, params, spec = load_policy(out, expect_spec=envs.spec("causal_chain"))
  obs = jnp.linspace(-1, 1, spec.obs_size)
  a1 = jax.jit(policy_fn)(params, obs, jax.random.PRNGKey(0))
  a2 = jax.jit(policy_fn)(params, obs, jax.random.PRNGKey(1))
  assert a1.shape == (spec.action_size,)
  np.testing.assert_array_equal(a1, a2)  # deterministic
  assert np.all(np.abs(np.asarray(a1)) <= 1.0)
  _, early_params, _ = load_policy(out, step="0.25")
  assert jax.tree.structure(early_params) == jax.tree.structure(params)


def test_wrong_env_is_refused(run):
  _, out = run
  with pytest.raises(ValueError, match="trained on causal_chain, not usable on causal_chain_nonlinear"):
    load_policy(out, expect_spec=envs.spec("causal_chain_nonlinear", n_state=7))


def test_bad_train_config():
  with pytest.raises(ValueError, match="unknown algo"):
    TrainConfig(env="hopper", algo="dqn")
  with pytest.raises(ValueError, match="unknown ppo option"):
    TrainConfig(env="hopper", overrides={"learning_rat": 1e-3}).brax_kwargs()
