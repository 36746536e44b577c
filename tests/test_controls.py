"""Placebo controls (`c2net_jax.evaluate.controls`): the control weightings, that they run paired with the causal
arm in one call, that none is chosen on held-out seeds, and the verdict's rule. A linear policy on
causal_chain stands in for a trained one (no training, no MJX)."""

from __future__ import annotations

import dataclasses

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax.evaluate import controls
from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout
from c2net_jax.evaluate.sweep import SweepConfig, sweep_and_select
from c2net_jax.report.markdown import controls_markdown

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
  assert "curves" in causal and "curves" not in same  # only the causal arm's are plotted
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


def test_regression_weights_recover_a_known_linear_effect_under_confounding():
  """Returns G = 2 a0 - 3 a1 + 5 s0 with a0 driven by s0 (a confounder): regressing on the state too
  recovers the actions' own effects; an action without a path in W gets 0."""
  from types import SimpleNamespace

  rng = np.random.default_rng(0)
  n = 20_000
  s = rng.normal(size=(n, 2))
  a = rng.normal(size=(n, 3))
  a[:, 0] += 2.0 * s[:, 0]
  G = 2 * a[:, 0] - 3 * a[:, 1] + 5 * s[:, 0] + 0.1 * rng.normal(size=n)
  data = SimpleNamespace(obs=s, action=a, returns=G[:, None])
  W = np.array([[1.0], [1.0], [0.0]])
  got = controls.regression_weights(data, W)
  np.testing.assert_allclose(got[:2, 0], [2.0, -3.0], atol=0.01)
  assert got[2, 0] == 0.0
  naive = np.linalg.lstsq(np.c_[np.ones(n), a[:, :2]], G, rcond=None)[0][1]
  assert abs(naive - 2.0) > 1.0  # without the state the confounded effect is far off


def test_random_graph_keeps_edge_counts_per_output(chain_data):
  from c2net_jax.discover import DiscoverConfig, discover_graph

  graph = discover_graph(chain_data, DiscoverConfig())
  shuffled = controls.random_graph(graph, seed=3)
  np.testing.assert_array_equal(shuffled.adjacency.sum(0), graph.adjacency.sum(0))
  assert shuffled.num_edges == graph.num_edges and (shuffled.adjacency != graph.adjacency).any()
  np.testing.assert_array_equal(controls.random_graph(graph, seed=3).adjacency, shuffled.adjacency)


def test_random_graph_control_is_redrawn_until_an_action_reaches_a_reward(chain_data):
  """A random graph in which no action reaches a reward attributes nothing; the control draws the
  next seed instead, and keeps the first draw that has a path."""
  from c2net_jax.discover import DiscoverConfig, discover_graph
  from c2net_jax.ncm import build_topology

  graph = discover_graph(chain_data, DiscoverConfig())
  # One reward with one parent, an action: a random draw of that one parent misses the actions
  # whenever it picks a state input.
  adjacency = graph.adjacency.copy()
  adjacency[:, graph.n_state :] = False
  adjacency[graph.n_state, graph.n_state] = True
  sparse = dataclasses.replace(graph, adjacency=adjacency)

  def has_path(g) -> bool:
    try:
      build_topology(g, 1)
      return True
    except ValueError:
      return False

  draws = [has_path(controls.random_graph(sparse, s)) for s in range(40)]
  assert has_path(sparse) and not all(draws) and any(draws)
  bad = draws.index(False)
  got = controls.random_graph_with_path(sparse, seed=bad)
  first = bad + draws[bad:].index(True)
  assert got.meta["random_graph_seed"] == first and has_path(got)
  np.testing.assert_array_equal(got.adjacency, controls.random_graph(sparse, first).adjacency)
  good = draws.index(True)  # a draw that has a path is kept as it is
  np.testing.assert_array_equal(
    controls.random_graph_with_path(sparse, seed=good).adjacency,
    controls.random_graph(sparse, good).adjacency,
  )


def test_data_controls_fit_and_run_beside_the_causal_arm(chain_data, setup, request):
  """regression and random-graph weightings from the transitions run in the same sweep as the rest."""
  if request.node.callspec.params["setup"]:
    pytest.skip("the deterministic policy covers it (the fit is the cost)")
  from c2net_jax.discover import DiscoverConfig, discover_graph
  from c2net_jax.ncm import NCMConfig, fit_ncm

  env, spec, params, rollout, _ = setup
  graph = discover_graph(chain_data, DiscoverConfig())
  fitted = fit_ncm(chain_data, graph, NCMConfig(hidden=8, epochs=2))
  extra = controls.data_controls(fitted, chain_data)
  assert [label for label, _ in extra] == ["regression", "random-graph"]
  W = np.asarray(fitted.precomputed_weights)
  for _, w in extra:
    assert w.shape == W.shape and np.isfinite(w).all()
  assert (extra[0][1][W == 0] == 0).all()
  result = controls.sweep_with_controls(rollout, spec, params, W, SWEEP, extra)
  assert set(result["controls"]) == {"regression", "random-graph"}
  assert result["verdict"]["strongest_control"] in result["controls"]


def test_snapshot_controls_are_each_policys_own_controls_sweep(setup):
  """`sweep_snapshots_with_controls` gives every policy what `sweep_with_controls` gives it alone:
  the same choices, grid and causal-vs-control comparisons (the same episodes), in one call."""
  env, spec, params, rollout, W = setup
  weak = 0.3 * params
  ctl = [("negated", -W), ("random-0", controls.control_weights(W, seed=0)[-1][1])]
  out = controls.sweep_snapshots_with_controls(
    rollout, spec, [weak, params], ["0.5", "latest"], W, SWEEP, ctl
  )
  assert [s["label"] for s in out["snapshots"]] == ["0.5", "latest"]
  assert out["timing"]["arms"] == 1 + 3 * 4
  baselines = []
  for snap, p in zip(out["snapshots"], [weak, params]):
    alone = controls.sweep_with_controls(rollout, spec, p, W, SWEEP, ctl)
    assert snap["chosen"] == alone["causal"]["chosen"]
    np.testing.assert_allclose(
      [g["heldout_mean"] for g in snap["grid"]],
      [g["heldout_mean"] for g in alone["causal"]["grid"]],
      rtol=1e-5,
    )
    for label in ("negated", "random-0"):
      assert snap["controls"]["controls"][label]["chosen"] == alone["controls"][label]["chosen"]
      assert snap["controls"]["causal_vs_control"][label]["diff_mean"] == pytest.approx(
        alone["causal_vs_control"][label]["diff_mean"], rel=1e-4, abs=1e-4
      )
    for key in ("attributable", "strongest_control"):
      assert snap["controls"]["verdict"].get(key) == alone["verdict"].get(key)
    assert "curves" in snap and "curves" not in snap["controls"]["controls"]["negated"]
    baselines.append(snap["heldout"]["return"]["baseline_mean"])
  assert baselines[0] != pytest.approx(baselines[1])  # the two policies really differ


def test_inert_controls_are_left_out_and_named(setup):
  """A control that changes no action is no placebo: its every arm is the uncorrected policy, so it
  "matches" a causal arm that loses. All-zero weights are left out before the sweep; weights that
  leave every action unchanged all the same (a constant c = W' m under the effect weighting: uniform
  softmax, gain 1) are left out after it. Neither is named the strongest control."""
  env, spec, params, rollout, W = setup
  zero, uniform = np.zeros_like(W), np.ones_like(W)
  given = [
    ("zero", zero),
    ("uniform", uniform),
    ("absent", None, "not run: every fit inert"),  # as `data_controls` leaves one out
    ("negated", -W, "drawn twice"),
  ]
  res = controls.sweep_with_controls(rollout, spec, params, W, SWEEP, given)
  assert res["excluded"] == {
    "zero": controls.ZERO_WEIGHTS,
    "absent": "not run: every fit inert",
    "uniform": controls.INERT_ARMS,
  }
  assert res["notes"] == {"negated": "drawn twice"}
  assert set(res["controls"]) == set(res["causal_vs_control"]) == {"negated"}
  assert (
    set(res["control_weights"]) == {"uniform", "negated"} and res["timing"]["arms"] == 1 + 3 * 4
  )
  assert res["verdict"]["strongest_control"] == "negated"
  assert "Excluded as no placebo: zero (" in res["verdict"]["sentence"]
  text = controls_markdown(controls.as_sweep_result(res))
  assert "| zero | excluded: " in text and "| uniform | excluded: " in text
  assert "- negated: drawn twice" in text
  # A sweep recorded before the rule (the inert control kept, and the strongest by construction
  # where the causal arm loses) gets the same controls and verdict from `screen`.
  old = controls.as_sweep_result(
    controls.sweep_with_controls(rollout, spec, params, W, SWEEP, [("negated", -W)])
  )
  recorded = {
    **old,
    "controls": {
      **old["controls"],
      "controls": {**old["controls"]["controls"], "zero": _inert_result(old)},
      "causal_vs_control": {
        **old["controls"]["causal_vs_control"],
        "zero": {"diff_mean": -1e9, "diff_ci": (-2e9, 0.0)},
      },
      "control_weights": {**old["controls"]["control_weights"], "zero": zero.tolist()},
    },
  }
  again = controls.screen(recorded)["controls"]
  assert again["excluded"] == {"zero": controls.ZERO_WEIGHTS}
  assert set(again["causal_vs_control"]) == {"negated"}
  assert again["verdict"]["strongest_control"] == "negated"


def _inert_result(result):
  """`result` as an inert weighting records it: every arm's means equal to the uncorrected arm's."""
  first = result["grid"][0]
  grid = [
    {**g, "val_mean": first["val_mean"], "heldout_mean": first["heldout_mean"]}
    for g in result["grid"]
  ]
  return {**{k: v for k, v in result.items() if k not in ("controls", "curves")}, "grid": grid}


def test_random_graph_control_is_redrawn_while_its_ncm_is_inert(monkeypatch):
  """An NCM fitted on a random graph can attribute nothing to any action (weights all zero); the
  control then draws the next graph, at most `fits` fits, and says so, or is left out, noted."""
  from types import SimpleNamespace

  import c2net_jax.ncm

  graph = SimpleNamespace()
  fits = []

  def fake_random_graph_with_path(g, seed, horizon):
    return SimpleNamespace(meta={"random_graph_seed": seed})

  def fake_fit(data, g, config, seeds, progress_fn):
    fits.append(g.meta["random_graph_seed"])
    W = np.zeros((2, 1), np.float32) if g.meta["random_graph_seed"] < lives else np.ones((2, 1))
    return SimpleNamespace(precomputed_weights=W)

  monkeypatch.setattr(controls, "random_graph_with_path", fake_random_graph_with_path)
  monkeypatch.setattr(c2net_jax.ncm, "fit_ncm", fake_fit)
  monkeypatch.setattr(controls, "regression_weights", lambda data, W: np.zeros_like(W))
  fitted = SimpleNamespace(
    precomputed_weights=np.ones((2, 1)),
    graph=graph,
    config=SimpleNamespace(horizon=1),
    seeds=1,
  )
  lives = 0  # the first draw has weights
  assert [c[0] for c in controls.data_controls(fitted, None, seed=4)] == [
    "regression",
    "random-graph",
  ]
  assert len(controls.data_controls(fitted, None, seed=4)[1]) == 2 and fits == [4, 4]
  fits.clear()
  lives = 6  # seeds 4 and 5 are inert, 6 is not
  notes = []
  label, W, note = controls.data_controls(
    fitted, None, seed=4, progress_fn=lambda ev, info: notes.append((ev, info["message"]))
  )[1]
  assert label == "random-graph" and W.any() and fits == [4, 5, 6]
  assert "seed 4, 5" in note and "used seed 6" in note and notes[0][0] == "note"
  fits.clear()
  lives = 99  # every fit inert: left out, with the reason recorded by the sweep
  label, W, note = controls.data_controls(fitted, None, seed=0, fits=3)[1]
  assert W is None and fits == [0, 1, 2] and note.startswith("not run")
