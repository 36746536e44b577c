"""Bring your own policy and env: a policy saved the Brax way (`brax.io.model.save_params`) through
`load_policy` and `c2net pipeline --policy`, a corrected policy exported from the run reproducing
the sweep's corrected arm, the in-memory API for any `policy_fn`, and MuJoCo Playground tasks.

The pipeline run is causal_chain's (a policy trained for a few seconds, CPU budgets); the
Playground tests need the optional `playground` package and skip without it."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax import storage
from c2net_jax.cli import app
from c2net_jax.cli.common import run_app
from c2net_jax.training.policy import (
  BraxPolicyConfig,
  brax_policy_config,
  load_policy,
  parse_policy_network,
  sidecar_path,
)


def _save_brax(params, path):
  from brax.io import model

  model.save_params(str(path), jax.device_get(params))
  return path


# --- Brax-saved params ------------------------------------------------------------------------------


def test_policy_network_options_parse():
  fields = parse_policy_network(
    "env=hopper,algo=sac,hidden=256x256,activation=relu,normalize=false"
  )
  assert fields == {
    "env": "hopper",
    "algo": "sac",
    "normalize_observations": False,
    "network_factory_kwargs": {"hidden": [256, 256], "activation": "relu"},
  }
  assert parse_policy_network("hidden=[64, 64],algo=ppo")["network_factory_kwargs"] == {
    "hidden": [64, 64]
  }
  with pytest.raises(ValueError, match="not of the form key=value"):
    parse_policy_network("env")
  with pytest.raises(ValueError, match="not like 64x64"):
    parse_policy_network("hidden=wide")
  with pytest.raises(ValueError, match="unknown ppo network option"):
    BraxPolicyConfig(env="hopper", algo="ppo", network_factory_kwargs={"hidden_sizes": [8]})
  with pytest.raises(ValueError, match="algo must be ppo or sac"):
    BraxPolicyConfig(env="hopper", algo="ddpg")


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_brax_saved_params_act_as_the_run_they_came_from(algo, tmp_path, write_untrained_run):
  """The params of a run, saved with Brax's `save_params`, load with no sidecar but env and algo
  (hidden sizes read off the params) and act exactly as the run's own policy."""
  run = write_untrained_run("causal_chain", algo, tmp_path / "run")
  run_fn, params, spec = load_policy(run)
  path = _save_brax(params, tmp_path / "policy.pkl")
  network = f"env=causal_chain,algo={algo}"
  config = brax_policy_config(path, network)
  hidden = "policy_hidden_layer_sizes" if algo == "ppo" else "hidden_layer_sizes"
  assert config.network_factory_kwargs[hidden] == [16, 16]
  fn, loaded, brax_spec = load_policy(path, network=network, expect_spec=spec)
  assert brax_spec == spec
  obs = jax.random.normal(jax.random.PRNGKey(0), (5, spec.obs_size))
  key = jax.random.PRNGKey(1)
  np.testing.assert_array_equal(fn(loaded, obs, key), run_fn(params, obs, key))
  # A sidecar says the same; options given override it; params that do not fit are named.
  storage.write_json(sidecar_path(path), parse_policy_network(network))
  assert load_policy(path)[2] == spec
  with pytest.raises(ValueError, match="do not fit"):
    load_policy(path, network="hidden=8x8")
  with pytest.raises(ValueError, match="--step applies to c2net train runs"):
    load_policy(path, step=0)
  with pytest.raises(ValueError, match="not usable on causal_chain_nonlinear"):
    load_policy(path, expect_spec=envs.spec("causal_chain_nonlinear"))


def test_brax_saved_params_need_their_env(tmp_path, write_untrained_run, capsys):
  run = write_untrained_run("causal_chain", "ppo", tmp_path / "run")
  path = _save_brax(load_policy(run)[1], tmp_path / "policy.pkl")
  with pytest.raises(ValueError, match="needs its env and algo"):
    load_policy(path)
  (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
  with pytest.raises(ValueError, match="not a Brax-saved params file"):
    load_policy(tmp_path / "junk.pkl", network="env=causal_chain,algo=ppo")
  assert run_app(app, ["pipeline", "--policy", str(path), "--out", str(tmp_path / "p")]) == 2
  err = capsys.readouterr().err.strip()
  assert len(err.splitlines()) == 1 and "a Brax-saved policy needs its env" in err, err


# --- a Brax-saved policy through the pipeline, and its corrected policy exported -------------------

# The pipeline's smoke preset at test sizes (the CLI reads its budgets from the preset).
_SMALL_CPU = {
  "collect": {"num_transitions": 4096, "num_envs": 64},
  "ncm": {"epochs": 3, "hidden": 16},
  "ncm_seeds": 1,
  "eval": {"num_envs": 16, "num_steps": 100},
}


@pytest.fixture(scope="module")
def brax_pipeline(tmp_path_factory):
  """A causal_chain PPO policy trained for a few seconds, saved with Brax's `save_params` (no
  sidecar), and `c2net pipeline --policy` on it with test budgets."""
  from c2net_jax.pipeline import presets
  from c2net_jax.training.train import TrainConfig, train_baseline

  root = tmp_path_factory.mktemp("byo")
  overrides = {
    "num_timesteps": 5120,
    "policy_hidden_layer_sizes": (16, 16),
    "value_hidden_layer_sizes": (16, 16),
  }
  config = TrainConfig(
    env="causal_chain", algo="ppo", overrides=overrides, num_evals=2, final_eval_episodes=0
  )
  run = train_baseline(config, root / "run")
  path = _save_brax(load_policy(run)[1], root / "chain_ppo.pkl")
  out = root / "pipeline"
  saved = presets._CPU_BASE
  presets._CPU_BASE = _SMALL_CPU
  try:
    argv = ["pipeline", "--policy", str(path), "--env", "causal_chain", "--algo", "ppo"]
    rc = run_app(app, argv + ["--out", str(out)])
  finally:
    presets._CPU_BASE = saved
  assert rc == 0
  return path, run, out


def test_brax_saved_policy_through_the_pipeline(brax_pipeline):
  from c2net_jax.run_dir import RunDir

  path, run, out = brax_pipeline
  summary = storage.read_json(out / "summary.json")
  assert summary["config"]["policy"] == str(path)
  assert summary["baseline_final_eval_return"] is None  # nothing was trained here
  # The train stage keeps the file with its full sidecar, which the run's later readers load.
  kept = RunDir(out).policy()
  assert kept.name == "policy.pkl" and kept.read_bytes() == path.read_bytes()
  side = json.loads(sidecar_path(kept).read_text())
  assert side["env"] == "causal_chain" and side["algo"] == "ppo"
  assert side["network_factory_kwargs"]["policy_hidden_layer_sizes"] == [16, 16]
  # The sweep's uncorrected arm is the trained policy: the same returns as its own run's.
  from c2net_jax.evaluate.rollout import policy_returns

  fn, params, spec = load_policy(run)
  ev, seed = summary["config"]["eval"], summary["config"]["sweep"]["heldout_seed"]
  env = envs.make("causal_chain")
  mine = policy_returns(env, fn, params, spec, ev["num_envs"], seed, ev["num_steps"])
  np.testing.assert_allclose(
    mine["return_mean"], summary["heldout"]["return"]["baseline_mean"], rtol=1e-5
  )


def test_exported_corrected_policy_reproduces_the_sweep_arm(brax_pipeline, tmp_path, capsys):
  """`c2net export --corrected` of the run's held-out arm: its actions, rolled out from the sweep's
  held-out states, give that arm's episodes (returns and mean |action| per episode)."""
  from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout, rollout_for, run_arms
  from c2net_jax.run_dir import RunDir

  _, _, out = brax_pipeline
  summary = storage.read_json(out / "summary.json")
  arm = summary["heldout_arm"]
  assert arm["lam"] > 0  # the best corrected arm (or the chosen one)
  exported = tmp_path / "corrected"
  argv = ["export", "--corrected", str(out), "--out", str(exported)]
  argv += ["--lambda", str(arm["lam"]), "--tau", str(arm["tau"])]
  assert run_app(app, argv) == 0
  assert "corrected policy" in capsys.readouterr().out
  meta = json.loads((exported / "corrected.json").read_text())
  assert meta["correction"]["lam"] == arm["lam"] and meta["correction"]["tau"] == arm["tau"]
  assert meta["source"]["heldout_return"] == summary["heldout"]["return"]

  ev, seed = summary["config"]["eval"], summary["config"]["sweep"]["heldout_seed"]
  env = envs.make("causal_chain")
  base_fn, params, spec = load_policy(RunDir(out).policy(), expect_spec=env.spec)
  sweep_cfg = EvalConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in ev.items()})
  sweep_rollout = rollout_for(env, base_fn, spec, sweep_cfg)
  W = np.asarray(summary["precomputed_weights"]["W"], np.float32)
  key = jax.random.PRNGKey(seed)
  arms, _ = run_arms(sweep_rollout, params, W, None, [0.0, arm["lam"]], [1.0, arm["tau"]], key)

  fn, exported_params, exported_spec = load_policy(exported)  # the one format detector
  assert exported_spec == spec
  plain = make_paired_rollout(env, fn, spec, dataclasses.replace(sweep_cfg, mode="none"))
  zero = np.zeros_like(W)
  mine, _ = run_arms(plain, exported_params, zero, None, [0.0], [1.0], key)
  np.testing.assert_allclose(mine["returns"][0], arms["returns"][1], rtol=1e-5, atol=1e-4)
  np.testing.assert_allclose(
    mine["mean_abs_action"][0], arms["mean_abs_action"][1], rtol=1e-5, atol=1e-6
  )
  np.testing.assert_allclose(
    mine["returns"][0].sum(-1).mean(), summary["heldout"]["return"]["treated_mean"], rtol=1e-5
  )
  # The .npz alone, without the run: the same corrected actions on any states.
  from c2net_jax.training.policy import load_corrected

  alone, alone_params, _ = load_corrected(exported / "corrected_policy.npz")
  obs = jax.random.normal(jax.random.PRNGKey(3), (7, spec.obs_size))
  np.testing.assert_array_equal(
    jax.jit(alone)(alone_params, obs, key), jax.jit(fn)(exported_params, obs, key)
  )


def test_export_corrected_refusals(brax_pipeline, tmp_path, capsys):
  _, _, out = brax_pipeline
  cases = [
    (["--corrected", str(out), "--out", str(tmp_path / "a"), "--lambda", "0.5"], "both --lambda"),
    ([str(out), "--out", str(tmp_path / "b"), "--tau", "1"], "choose the setting of --corrected"),
    (["--corrected", str(tmp_path), "--out", str(tmp_path / "c")], "not a finished pipeline run"),
    (["--corrected", "--state", str(out), "--out", str(tmp_path / "d")], "give one"),
  ]
  for argv, message in cases:
    assert run_app(app, ["export"] + argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_fit_correction_corrects_any_policy_fn():
  """The in-memory API on a hand-written linear policy: W and a (lambda, tau) chosen for it, and a
  corrected function that applies `correct.correct_action` to the policy's actions."""
  from c2net_jax.evaluate import correct
  from c2net_jax.pipeline.correction import fit_correction
  from c2net_jax.pipeline import PipelineConfig

  env = envs.make("causal_chain")
  spec = env.spec

  def policy_fn(params, obs, key):
    return jnp.tanh(obs[..., : spec.action_size] @ params)

  params = 0.5 * jnp.eye(spec.action_size)
  config = PipelineConfig.for_preset(
    "causal_chain",
    **{
      "collect.num_transitions": 2048,
      "ncm.epochs": 2,
      "ncm.hidden": 16,
      "eval.num_envs": 8,
      "eval.num_steps": 50,
      "sweep.lams": (1.0,),
      "sweep.taus": (0.5,),
    },
  )
  events = []
  corrected, result = fit_correction(
    env, policy_fn, params, config, lambda s, e, i: events.append((s, e))
  )
  assert [s for s, e in events if e == "done"] == ["collect", "discover", "fit", "sweep"]
  assert corrected.W.shape == (spec.action_size, spec.num_rewards)
  assert corrected.correction.lam == result["chosen"]["lam"] in (0.0, 1.0)
  obs = jax.random.normal(jax.random.PRNGKey(0), (4, spec.obs_size))
  raw = policy_fn(params, obs, None)
  c = corrected.W @ correct.reward_mix(spec)
  expected = correct.correct_action(raw, c, corrected.correction.lam, corrected.correction.tau)
  np.testing.assert_allclose(corrected.act(obs, None), expected, rtol=1e-6)


# --- MuJoCo Playground -------------------------------------------------------------------------------


def test_playground_tasks_are_listed_without_building_them(capsys, monkeypatch):
  from envs.playground import DM_CONTROL_SUITE

  assert envs.namespaced_names()[: len(DM_CONTROL_SUITE)] == tuple(
    f"playground:{t}" for t in DM_CONTROL_SUITE
  )
  monkeypatch.setattr(envs, "names", lambda: ("causal_chain",))  # the registry's table aside
  assert run_app(app, ["envs"]) == 0
  assert "playground:CheetahRun" in capsys.readouterr().out
  with pytest.raises(ValueError, match="Menagerie"):
    envs.make("playground:Go1JoystickFlatTerrain")


def test_playground_specs_name_the_model():
  pytest.importorskip("mujoco_playground")
  cheetah = envs.spec("playground:CheetahRun")
  assert cheetah.obs_size == 17 and cheetah.action_size == 6 and cheetah.dt == 0.01
  assert cheetah.state_names[:3] == ("rootz_pos", "rooty_angle", "bthigh_angle")
  assert cheetah.state_names[8] == "rootx_vel" and cheetah.action_names[0] == "bthigh_ctrl"
  assert cheetah.reward_names == ("reward",)  # a product of tolerances: the total only
  assert cheetah.config["impl"] == "jax" and cheetah.episode_length == 1000
  assert envs.spec("playground:FishSwim").reward_names == ("in_target", "upright")
  with pytest.raises(ValueError, match="unknown option"):
    envs.make("playground:CheetahRun", impl="warp")
  pendulum = envs.spec("playground:PendulumSwingup")
  short = envs.spec("playground:PendulumSwingup", episode_length=200)
  assert pendulum.state_names == ("pole_xz", "pole_zz", "hinge_vel")
  assert short.episode_length == 200 and short.fingerprint() != pendulum.fingerprint()


@pytest.mark.mjx
def test_playground_task_steps_and_collects_on_the_cpu():
  """CartpoleSwingup (the cheapest task to compile) collected as transitions: its batched reset and
  step run in the collector's scan; everything finite, the reward (one component, the total) a
  DM Control reward in [0, 1], no termination; the Brax state carries MJX's data."""
  pytest.importorskip("mujoco_playground")
  from mujoco import mjx

  from c2net_jax.collect import CollectConfig, collect_transitions, random_policy

  env = envs.make("playground:CartpoleSwingup")
  spec = env.spec
  state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
  assert isinstance(state.pipeline_state, mjx.Data) and state.obs.shape == (spec.obs_size,)
  assert envs.reward_components(state).shape == (1,)
  data = collect_transitions(
    env, random_policy(spec.action_size), CollectConfig(num_transitions=512, num_envs=8)
  )
  assert len(data) == 512 and data.identity["env"] == "playground:CartpoleSwingup"
  for name in ("obs", "action", "next_obs", "rewards", "returns"):
    assert np.isfinite(getattr(data, name)).all(), name
  assert data.rewards.shape == (512, 1) and ((data.rewards >= 0) & (data.rewards <= 1)).all()
  assert not data.done.any()
  assert len(np.unique(data.obs[:, 0])) > 8  # the cart moves: the envs were stepped
