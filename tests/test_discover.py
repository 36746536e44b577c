"""Causal discovery: recovery of causal_chain's known graph, agreement with causal-learn, degenerate data."""

from __future__ import annotations

import json

import numpy as np
import pytest

import envs
from c2net_jax.discover import DiscoverConfig, discover_arrays, discover_graph, edge_metrics
from c2net_jax.discover.citests import fisherz_all_pairs
from c2net_jax.graph import CausalGraph
from c2net_jax.report.figures import draw_graph


def _hopper_sized(n: int = 5000, seed: int = 0):
  """Synthetic data of hopper's shape: 11 states + 3 actions -> 11 next states + 3 rewards.

  Correlated inputs (a random mixing of the states), a sparse linear SCM plus one nonlinear term so
  the p-values span (0, 1) rather than sitting at 0 or at uniform noise.
  """
  rng = np.random.default_rng(seed)
  s = rng.normal(size=(n, 11)) @ (np.eye(11) + 0.3 * rng.normal(size=(11, 11)))
  a = rng.uniform(-1, 1, size=(n, 3))
  x = np.concatenate([s, a], axis=1)
  coef = rng.normal(size=(14, 14)) * (rng.random((14, 14)) < 0.2) * 0.1
  y = x @ coef + 0.3 * np.tanh(x[:, [0]]) + rng.normal(size=(n, 14))
  return x, y


def _names(p, q):
  return [f"x{j}" for j in range(p)], [f"y{i}" for i in range(q)]


def test_fisherz_recovers_linear_chain(chain_data):
  true = envs.make("causal_chain").true_adjacency()
  graph = discover_graph(chain_data, DiscoverConfig(test="fisherz"))
  m = edge_metrics(graph.adjacency, true)
  assert m["precision"] >= 0.95 and m["recall"] >= 0.95, m
  assert (
    graph.input_names == chain_data.spec.input_names
    and graph.output_names == chain_data.spec.output_names
  )
  assert graph.adjacency.shape == (10, 8) and graph.meta["n_samples"] == 20_000
  assert np.all((graph.pvalue >= 0) & (graph.pvalue <= 1)) and np.all(
    (graph.score >= 0) & (graph.score <= 1)
  )
  assert set(graph.parents("drift")) == {"s4", "s5", "harm_0"}
  assert "idle_0" not in {e[0] for e in graph.edges()}


def test_backward_fisherz_recovers_linear_chain(chain_data):
  true = envs.make("causal_chain").true_adjacency()
  graph = discover_graph(chain_data, DiscoverConfig(test="fisherz", conditioning="backward"))
  m = edge_metrics(graph.adjacency, true)
  assert m["precision"] >= 0.95 and m["recall"] >= 0.95, m


def test_rff_finds_nonlinear_edges_fisherz_misses(chain_nonlinear_data):
  env = envs.make("causal_chain_nonlinear")
  true = env.true_adjacency()
  rff = discover_graph(chain_nonlinear_data, DiscoverConfig(test="rff"))
  lin = discover_graph(chain_nonlinear_data, DiscoverConfig(test="fisherz"))
  m_rff, m_lin = edge_metrics(rff.adjacency, true), edge_metrics(lin.adjacency, true)
  assert m_rff["recall"] >= 0.9 and m_rff["precision"] >= 0.9, m_rff
  # s0 has mean 0, so cos(2 s0) is uncorrelated with s0: the linear test cannot see s0 -> next_s1.
  assert m_lin["recall"] < m_rff["recall"] and m_lin["f1"] < m_rff["f1"], (m_lin, m_rff)
  assert "s0" not in lin.parents("next_s1") and "s0" in rff.parents("next_s1")
  assert lin.pvalue[lin.input_names.index("s0"), lin.output_names.index("next_s1")] > 0.01


def test_action_squares_find_a_quadratic_cost_the_linear_test_misses():
  """A known system: a control cost -(a0^2 + a1^2) with actions centred on zero is uncorrelated with
  either action, so plain Fisher-z drops both edges; with `action_squares` both are found, the
  linear edges stay as they were and no edge appears that the system does not have."""
  rng = np.random.default_rng(0)
  n = 20_000
  s = rng.normal(size=(n, 3))
  a = rng.uniform(-1, 1, size=(n, 2))
  x = np.concatenate([s, a], axis=1)
  y = np.stack(
    [
      s[:, 0] + 0.5 * a[:, 1] + 0.1 * rng.normal(size=n),  # next_s0 <- s0, a1
      s[:, 2] + 0.1 * rng.normal(size=n),  # next_s2 <- s2
      -(a[:, 0] ** 2 + a[:, 1] ** 2) + 0.05 * rng.normal(size=n),  # ctrl <- a0, a1 (quadratic)
      s[:, 1] + 0.1 * rng.normal(size=n),  # forward <- s1
    ],
    axis=1,
  )
  names_in = ["s0", "s1", "s2", "a0", "a1"]
  names_out = ["next_s0", "next_s2", "ctrl", "forward"]
  true = np.zeros((5, 4), bool)
  true[[0, 4], 0] = True
  true[2, 1] = True
  true[[3, 4], 2] = True
  true[1, 3] = True
  plain = discover_arrays(x, y, names_in, names_out, 3, DiscoverConfig())
  squares = discover_arrays(x, y, names_in, names_out, 3, DiscoverConfig(action_squares=True))
  assert not plain.adjacency[3:, 2].any()  # both quadratic edges missed
  assert plain.pvalue[3, 2] > 0.01 and plain.pvalue[4, 2] > 0.01
  np.testing.assert_array_equal(squares.adjacency, true)
  assert squares.pvalue[3, 2] < 1e-12 and squares.score[3, 2] > 0.5
  assert squares.meta["squared_edges"] == 2 and squares.meta["config"]["action_squares"]
  assert squares.input_names == tuple(names_in) and squares.pvalue.shape == (5, 4)
  np.testing.assert_array_equal(squares.adjacency[:3], plain.adjacency[:3])


def test_fisherz_pvalues_match_causallearn():
  from causallearn.utils.cit import CIT

  x, y = _hopper_sized()
  p, q = x.shape[1], y.shape[1]
  ours, _ = fisherz_all_pairs(x, y)
  cit = CIT(np.concatenate([x, y], axis=1), "fisherz")
  ref = np.array(
    [[cit(j, p + i, [k for k in range(p) if k != j]) for i in range(q)] for j in range(p)]
  )
  assert 0.05 < np.mean(ref < 0.01) < 0.95  # a mix of clear edges and non-edges
  assert np.max(np.abs(ours - ref)) <= 1e-6
  names_in, names_out = _names(p, q)
  graph = discover_arrays(x, y, names_in, names_out, 11, DiscoverConfig())
  assert np.max(np.abs(graph.pvalue - ref)) <= 1e-6


def test_backward_pvalues_match_causallearn_given_final_parents():
  from causallearn.utils.cit import CIT

  x, y = _hopper_sized(seed=1)
  p, q = x.shape[1], y.shape[1]
  names_in, names_out = _names(p, q)
  graph = discover_arrays(
    x, y, names_in, names_out, 11, DiscoverConfig(conditioning="backward", threshold=0.0)
  )
  cit = CIT(np.concatenate([x, y], axis=1), "fisherz")
  for i in range(q):
    parents = [j for j in range(p) if graph.pvalue[j, i] < graph.meta["alpha"]]
    assert parents == list(np.flatnonzero(graph.adjacency[:, i]))
    for j in parents:
      ref = cit(j, p + i, [k for k in parents if k != j])
      assert abs(graph.pvalue[j, i] - ref) <= 1e-6


def test_constant_and_duplicate_inputs_are_excluded():
  x, y = _hopper_sized(n=2000)
  x[:, 3] = 1.5
  x[:, 7] = x[:, 2]
  y[:, 5] = 0.0
  names_in, names_out = _names(14, 14)
  for test in ("fisherz", "rff"):
    graph = discover_arrays(x, y, names_in, names_out, 11, DiscoverConfig(test=test))
    assert graph.meta["excluded_inputs"] == {"x3": "constant", "x7": "duplicate of x2"}
    assert graph.meta["excluded_outputs"] == {"y5": "constant"}
    assert not graph.adjacency[[3, 7]].any() and not graph.adjacency[:, 5].any()
    assert np.all(graph.pvalue[[3, 7]] == 1.0) and np.all(graph.score[[3, 7]] == 0.0)
    assert np.all(np.isfinite(graph.pvalue)) and np.all(np.isfinite(graph.score))


def test_deterministic_output_is_flagged_not_singular():
  x, y = _hopper_sized(n=2000)
  y[:, 0] = 2 * x[:, 0] - x[:, 4]
  names_in, names_out = _names(14, 14)
  graph = discover_arrays(x, y, names_in, names_out, 11, DiscoverConfig())
  assert graph.meta["deterministic_outputs"] == ["y0"]
  assert graph.parents("y0") == ["x0", "x4"]


def test_nan_and_too_few_samples_raise(chain_data):
  small = chain_data.subset(np.arange(50))
  with pytest.raises(ValueError, match="too few"):
    discover_graph(small, DiscoverConfig())
  x, y = _hopper_sized(n=500)
  x[10, 2] = np.nan
  names_in, names_out = _names(14, 14)
  with pytest.raises(ValueError, match="NaN/inf inputs .*x2"):
    discover_arrays(x, y, names_in, names_out, 11)
  x[10, 2] = 0.0
  y[3, 1] = np.inf
  with pytest.raises(ValueError, match="NaN/inf outputs .*y1"):
    discover_arrays(x, y, names_in, names_out, 11)


@pytest.mark.parametrize(
  "bad",
  [
    dict(test="kci"),
    dict(alpha=0.0),
    dict(threshold=1.0),
    dict(conditioning="pc"),
    dict(screen_alpha=0.001),
    dict(num_features=11),
    dict(test="rff", action_squares=True),
    dict(action_squares="yes"),
  ],
)
def test_bad_config_raises(bad):
  with pytest.raises(ValueError, match="discover"):
    DiscoverConfig(**bad)


def test_cli_writes_graph_files(chain_data, tmp_path):
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  path = chain_data.subset(np.arange(3000)).save(tmp_path / "data.npz")
  out = tmp_path / "graph"
  assert run_app(app, ["discover", "--data", str(path), "--alpha", "0.01", "--out", str(out)]) == 0
  graph = CausalGraph.load(out / "graph.json")
  assert graph.num_edges > 0 and graph.meta["test"] == "fisherz"
  assert (out / "graph.dot").read_text().startswith("digraph")
  assert (out / "graph.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  config = json.loads((out / "discover_config.json").read_text())
  assert config["test"] == "fisherz" and config["alpha"] == 0.01 and config["threshold"] == 0.1
  assert run_app(app, ["discover", "--data", str(tmp_path / "missing.npz")]) == 2
  assert run_app(app, ["discover", "--data", str(path), "--test", "kci", "--out", str(out)]) == 2


def test_draw_graph_handles_empty_graph(tmp_path):
  spec = envs.spec("causal_chain")
  shape = (len(spec.input_names), len(spec.output_names))
  graph = CausalGraph.for_spec(spec, np.zeros(shape, bool), np.zeros(shape), np.ones(shape))
  assert draw_graph(graph, tmp_path / "g.png").stat().st_size > 0
