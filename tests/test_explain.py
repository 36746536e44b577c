"""`c2net explain` on the frozen hopper run (tests/data/hopper-ppo-sb3): the text names the env's variables and its numbers are
those of the W the correction used; the contrast's first-order shares agree with the NCM's own
predictions; causal paths on a graph of known structure."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import numpy as np
import pytest

from c2net_jax.report import explain
from c2net_jax.graph import CausalGraph

RUN = Path(__file__).resolve().parents[1] / "tests" / "data" / "hopper-ppo-sb3"  # a frozen run


@pytest.fixture(scope="module")
def hopper():
  """The committed run's explainer, hopper's initial pose at rest as an observation (Gym's layout:
  qpos without x, then qvel; read off MuJoCo's model, so no MJX program is compiled) and the policy's
  action there."""
  import mujoco

  import envs
  from c2net_jax.training.policy import load_policy

  ex, policy_dir = explain.load(RUN)
  env = envs.make("hopper")
  data = mujoco.MjData(env.unwrapped.sys.mj_model)
  obs = np.concatenate([data.qpos[1:], data.qvel]).astype(np.float32)
  assert obs.shape == (env.spec.obs_size,)
  policy_fn, params, _ = load_policy(policy_dir, expect_spec=env.spec)
  raw = np.asarray(policy_fn(params, obs, jax.random.PRNGKey(0)))
  return ex, obs, raw


def test_decision_text_names_real_variables_and_matches_W(hopper):
  ex, obs, raw = hopper
  from c2net_jax import storage

  summary = storage.read_json(RUN / "summary.json")
  W = np.asarray(summary["precomputed_weights"]["W"])
  dec = explain.decision(ex, obs, raw)
  np.testing.assert_allclose(dec["W"], W, rtol=1e-6)
  assert (dec["lam"], dec["tau"]) == (summary["heldout_arm"]["lam"], summary["heldout_arm"]["tau"])
  con = explain.contrast(ex, obs, np.asarray(dec["corrected_action"]), raw)
  text = explain.text(dec, con)
  lines = {
    ln.split(":")[0][2:]: ln for ln in text.splitlines() if ln.startswith("- ") and ":" in ln
  }
  for j, name in enumerate(ex.spec.action_names):
    line = lines[name]
    for k, reward in enumerate(ex.spec.reward_names):
      shown = float(re.search(rf"{reward} ([+-][0-9.e+-]+)", line.split("weights:")[1]).group(1))
      assert shown == pytest.approx(W[j, k], rel=1e-3, abs=1e-6), (name, reward)
    c = float(re.search(r"causal weight c ([+-][0-9.e+-]+)", line).group(1))
    assert c == pytest.approx(W[j] @ ex.mix, rel=1e-3)
    raw_shown, corr_shown = map(float, re.findall(r"([+-]\d+\.\d{3})", line)[:2])
    assert raw_shown == pytest.approx(raw[j], abs=5e-4)
    assert corr_shown == pytest.approx(dec["corrected_action"][j], abs=5e-4)
  gains = np.array([d["gain"] for d in dec["dims"]])
  assert gains.mean() == pytest.approx(1.0, abs=1e-5)  # the 1/d de-centring
  assert {d["change"] for d in dec["dims"]} <= {"amplified", "damped", "unchanged"}


def test_contrast_shares_agree_with_the_ncm_predictions(hopper):
  """Each dimension's first-order share of a small change is the NCM's own predicted change: its
  central difference of the predicted return (the model's outputs, not its derivative)."""
  ex, obs, raw = hopper
  h = 1e-2
  for j in range(ex.spec.action_size):
    e = np.zeros_like(raw)
    e[j] = h
    con = explain.contrast(ex, obs, raw + e, raw)
    up, down = (explain.predicted_returns(ex, obs, raw + s * e) @ ex.mix for s in (1, -1))
    assert con["first_order_difference"] / h == pytest.approx((up - down) / (2 * h), rel=0.1)
    assert [d["action"] for d in con["dims"]] == [ex.spec.action_names[j]]


def test_counterfactual_of_the_actual_value_changes_nothing(hopper):
  ex, obs, raw = hopper
  same = explain.counterfactual(ex, obs, raw, 0, float(raw[0]))
  assert same["predicted_return_actual"] == same["predicted_return_intervened"]
  assert all(s["actual"] == s["intervened"] for s in same["next_state"])
  with pytest.raises(ValueError, match="out of range"):
    explain.counterfactual(ex, obs, raw, ex.spec.action_size, 0.0)


def test_action_paths_on_a_known_graph():
  """a0 -> s1 -> r0 (two steps) and a1 -> r0 (one step); s0 is nobody's child of an action."""
  inputs, outputs = ("s0", "s1", "a0", "a1"), ("next_s0", "next_s1", "r0")
  adj = np.zeros((4, 3), bool)
  adj[2, 1] = adj[1, 2] = adj[3, 2] = adj[0, 0] = True
  graph = CausalGraph(inputs, outputs, 2, adj, adj.astype(float), np.where(adj, 0.0, 1.0))
  weights = np.zeros((4, 3))
  weights[2, 1], weights[1, 2], weights[3, 2], weights[0, 0] = 1.0, 0.5, 1.0, 1.0
  paths = explain.action_paths(graph, weights, steps=2, threshold=0.0)
  got = {tuple(p["path"]): round(p["strength"], 6) for p in paths}
  assert got == {("a1", "r0"): 1.0, ("a0", "s1[t+1]", "r0[t+1]"): 0.5}
  assert explain.action_paths(graph, weights, steps=1, threshold=0.0)[0]["path"] == ["a1", "r0"]
  sub = explain.subgraph(graph, weights, threshold=0.6)
  assert {(e["source"], e["target"]) for e in sub["edges"]} == {
    ("a0", "next_s1"),
    ("a1", "r0"),
    ("s0", "next_s0"),
  }
  assert "cluster_action" in explain.to_dot(sub)


def test_explain_cli_writes_every_output_and_refuses_bad_input(tmp_path, capsys):
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  argv = ["explain", "--run", str(RUN), "--step", "0", "--out", str(tmp_path / "x")]
  assert run_app(app, argv + ["--intervene", "leg_joint_torque=0.2"]) == 0
  for name in ("explanation.md", "explanation.json", "subgraph.json", "subgraph.dot"):
    assert (tmp_path / "x" / name).stat().st_size > 0, name
  for fmt in ("png", "svg"):
    assert (tmp_path / "x" / f"causal_paths.{fmt}").stat().st_size > 0
  assert "leg_joint_torque" in (tmp_path / "x" / "explanation.md").read_text()
  capsys.readouterr()
  for extra, message in (
    (["--intervene", "bogus=1"], "--intervene"),
    (["--alternative", "0.1,0.2"], "--alternative"),
    (["--episode", "-1"], "--episode"),
  ):
    assert run_app(app, argv + ["--force"] + extra) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("c2net: error: ") and message in err and len(err.splitlines()) == 1, err
  assert run_app(app, ["explain", "--run", str(tmp_path)]) == 2
  assert run_app(app, argv) == 2  # the earlier explanation is not overwritten without --force
  assert "already holds explanation.json" in capsys.readouterr().err
