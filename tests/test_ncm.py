"""The neural causal model: signed causal weights on causal_chain, training, sparsity, vmapped seeds,
graph validation and save/load. Small models and short training keep each test to seconds."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jraph
import numpy as np
import pytest
import scipy.stats

import envs
from c2net_jax.data import discounted_returns
from c2net_jax.graph import CausalGraph
from c2net_jax.ncm import (
  FittedNCM,
  NCMConfig,
  build_model,
  build_topology,
  fit_ncm,
  fit_ncm_sweep,
  graphs_tuple,
  make_train_fn,
  member_keys,
)

SMALL = NCMConfig(
  hidden=16, layers=3, epochs=6, batch_size=128, lr=3e-3, lambda_sparse=1e-3, val_fraction=0.1
)


def _with_gamma(data, gamma: float):
  """`data` with its returns recomputed at discount `gamma` (episodes are contiguous row blocks)."""
  ended = np.append(data.episode_id[1:] != data.episode_id[:-1], True)
  returns = discounted_returns(data.rewards[:, None, :], ended[:, None], gamma)[:, 0]
  return dataclasses.replace(data, returns=returns)


def _graph(spec, adjacency) -> CausalGraph:
  adjacency = np.asarray(adjacency, bool)
  return CausalGraph.for_spec(
    spec, adjacency, adjacency.astype(np.float32), np.where(adjacency, 0.0, 1.0)
  )


@pytest.fixture(scope="module")
def chain():
  return envs.make("causal_chain")


@pytest.fixture(scope="module")
def short_data(chain_data):
  # With gamma = 0.5 the return is dominated by the immediate effect that true_action_influence()
  # reports (with gamma = 0.99 the chain s0 -> ... -> s5 makes helpful actions raise `drift` too).
  return _with_gamma(chain_data.subset(np.arange(8000)), 0.5)


@pytest.fixture(scope="module")
def fitted_gnn(chain, short_data):
  return fit_ncm(short_data, _graph(chain.spec, chain.true_adjacency()), SMALL, seeds=2)


def test_gnn_weights_rank_with_true_influence(chain, fitted_gnn):
  truth = chain.true_action_influence()
  w = fitted_gnn.precomputed_weights
  assert w.shape == (chain.action_size, 2)
  rho = scipy.stats.spearmanr(w.sum(axis=1), truth.sum(axis=1)).statistic
  assert rho >= 0.9, (rho, w)
  roles = np.asarray(chain.action_roles)
  harm, help_, idle = roles == "harm", roles == "help", roles == "idle"
  assert w.sum(axis=1)[harm].max() < w.sum(axis=1)[~harm].min()  # harmful actions lowest
  assert (
    w[help_, 0].min() > 0 and w[harm, 1].max() < 0
  )  # signed: help raises progress, harm lowers drift
  assert np.allclose(w[idle], 0.0)  # no edge in the true graph: exactly no effect
  # The state-dependent weights agree in sign with the dataset average at a typical state.
  w_s = fitted_gnn.weights(np.zeros(chain.observation_size, np.float32))
  assert np.all(np.sign(w_s[help_, 0]) > 0) and np.all(w_s[harm, 1] < 0)


def test_bfloat16_training_keeps_the_weights(chain, short_data, fitted_gnn):
  """Mixed precision (train_dtype bfloat16) trains the same model: float32 parameters, a falling loss,
  W ranked with the true influence and close to the float32 fit's; baselines refuse it."""
  bf = fit_ncm(
    short_data,
    _graph(chain.spec, chain.true_adjacency()),
    dataclasses.replace(SMALL, train_dtype="bfloat16"),
    seeds=2,
  )
  assert all(p.dtype == np.float32 for p in jax.tree.leaves(bf.params))
  curve = bf.curve["train_mse"][0]
  assert curve[-1] < curve[0]
  w, w32 = bf.precomputed_weights, fitted_gnn.precomputed_weights
  truth = chain.true_action_influence()
  assert scipy.stats.spearmanr(w.sum(axis=1), truth.sum(axis=1)).statistic >= 0.9, w
  assert np.abs(w - w32).max() <= 0.25 * np.abs(w32).max(), (w, w32)
  with pytest.raises(ValueError, match="gnn model only"):
    NCMConfig(model="mlp", train_dtype="bfloat16")
  with pytest.raises(ValueError, match="train_dtype must be one of"):
    NCMConfig(train_dtype="float16")


def test_loss_decreases(fitted_gnn):
  for key in ("train_mse", "val_mse"):
    curve = fitted_gnn.curve[key][0]
    assert curve.shape == (SMALL.epochs,)
    assert np.all(np.isfinite(curve))
    assert curve[-1] < curve[0], (key, curve)


def test_sparsity_drives_irrelevant_edges_to_zero(chain, short_data):
  adj = chain.true_adjacency().copy()
  idle = chain.spec.obs_size + chain.action_roles.index("idle")
  adj[idle, :] = True  # spurious edges: the idle action -> every output
  graph = _graph(chain.spec, adj)
  true_edges = chain.true_adjacency()

  # Both lambdas are trained in one vmapped call.
  fits = fit_ncm_sweep(short_data.subset(np.arange(4000)), graph, SMALL, lambdas=[0.0, 0.05])
  assert [f.config.lambda_sparse for f in fits] == [0.0, 0.05]
  dense, sparse = (f.edge_weights[idle].mean() / f.edge_weights[true_edges].mean() for f in fits)
  assert sparse < 0.5 * dense and sparse < 0.2, (dense, sparse)


def test_vmapped_seeds_match_separate_runs(chain, short_data):
  cfg = dataclasses.replace(SMALL, epochs=2)
  data = short_data.subset(np.arange(2000))
  graph = _graph(chain.spec, chain.true_adjacency())
  model = build_model(graph, cfg)
  x = jnp.asarray(np.concatenate([data.obs, data.action], 1))
  y = jnp.asarray(data.returns)
  train = make_train_fn(model, cfg, len(data))
  keys = member_keys(0, 3)
  lam, lr = jnp.full(3, cfg.lambda_sparse), jnp.full(3, cfg.lr)
  p_all, c_all = jax.jit(jax.vmap(train, in_axes=(0, 0, 0, None, None, None, None)))(
    keys, lam, lr, x, y, x[:256], y[:256]
  )
  single = jax.jit(train)
  for i in range(3):
    p_i, c_i = single(keys[i], lam[i], lr[i], x, y, x[:256], y[:256])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a[i], b, rtol=2e-4, atol=2e-5), p_all, p_i)
    np.testing.assert_allclose(c_all["loss"][i], c_i["loss"], rtol=2e-4)
  assert not np.allclose(c_all["loss"][0], c_all["loss"][1])  # members differ (distinct keys)


def _literal_gnn(topo, params, x, layers: int, state_conditioned: bool):
  """The GNN-NCM of the module docstring computed literally over the graph's `jraph.GraphsTuple`: every
  node in every layer, per-edge messages summed by `jraph.segment_sum`."""

  def dense(p, h):
    return h @ p["kernel"] + p["bias"]

  g = graphs_tuple(topo)
  var, step, inp = g.nodes["var"], g.nodes["step"], g.nodes["input"]
  snd, rcv, n_nodes = g.senders, g.receivers, int(g.n_node[0])
  vals = jnp.where((inp >= 0)[:, None], x.T[np.maximum(inp, 0)], 0.0)
  h = (
    vals[..., None] * params["value_proj"][var][:, None]
    + (params["var_embed"][var] + params["step_embed"][step])[:, None]
  )
  omega = jnp.broadcast_to(
    params["edge_weight"][g.edges["base_edge"]][:, None], (len(snd), x.shape[0])
  )
  if state_conditioned:
    gate = dense(
      params["gate_out"],
      jax.nn.relu(dense(params["gate_hidden"], jnp.concatenate([h[snd], h[rcv]], -1))),
    )
    omega = omega * 2.0 * jax.nn.sigmoid(gate[..., 0])
  norm = g.nodes["in_norm"][:, None, None]
  for layer in range(layers):
    agg = jraph.segment_sum(
      dense(params[f"message_{layer}"], h)[snd] * omega[..., None], rcv, n_nodes
    )
    h = jax.nn.relu(dense(params[f"update_{layer}"], h) + agg * norm)
  z = jnp.transpose(h[np.asarray(topo.readout)], (1, 0, 2)).reshape(x.shape[0], -1)
  r = params["Readout_0"]
  z = jax.nn.relu(dense(r["Dense_1"], jax.nn.relu(dense(r["Dense_0"], z))))
  return dense(r["Dense_2"], z), jnp.abs(omega[: topo.n_base]).T


@pytest.mark.parametrize("aggregation", ["segment", "dense"])
def test_gnn_computes_the_literal_message_passing(chain, aggregation):
  """The GNN only computes what the readout needs, the first layer factored (see GNN), and sums messages
  per edge or through the weighted adjacency: its outputs and gradients equal the literal every-node,
  every-layer computation up to float rounding. Horizon 2 with the state-conditioned gate: every part
  of the model at once (horizon 1 without the gate is the split call's, below)."""
  cfg = dataclasses.replace(SMALL, horizon=2, layers=3, state_conditioned=True)
  graph = _graph(
    chain.spec, chain.true_adjacency()
  )  # the idle action has no edge: its node is never used
  model, topo = (
    build_model(graph, cfg).clone(aggregation=aggregation),
    build_topology(graph, cfg.horizon),
  )
  x = jax.random.normal(jax.random.PRNGKey(0), (32, graph.n_state + graph.n_action))

  @jax.jit
  def init(key):  # moved off the init, where biases and the gate's last layer are 0
    leaves, tree = jax.tree.flatten(model.init(key, x[:1])["params"])
    keys = jax.random.split(jax.random.fold_in(key, 1), len(leaves))
    return jax.tree.unflatten(
      tree, [a + 0.1 * jax.random.normal(k, a.shape) for a, k in zip(leaves, keys)]
    )

  params = init(jax.random.PRNGKey(1))

  def with_grads(forward):  # (pred, strength, d sum(pred^2) / d (params, x)), in one jitted call
    def f(p, x):
      pred, strength = forward(p, x)
      return (
        pred,
        strength,
        jax.grad(lambda p, x: jnp.sum(forward(p, x)[0] ** 2), argnums=(0, 1))(p, x),
      )

    return jax.jit(f)(params, x)

  def gnn(p, x):
    pred, aux = model.apply({"params": p}, x)
    return pred, aux["strength"]

  pred, strength, grad = with_grads(gnn)
  ref_pred, ref_strength, ref_grad = with_grads(
    lambda p, x: _literal_gnn(topo, p, x, cfg.layers, cfg.state_conditioned)
  )
  assert float(jnp.std(pred)) > 1e-3
  np.testing.assert_allclose(np.asarray(pred), np.asarray(ref_pred), rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(np.asarray(strength), np.asarray(ref_strength), rtol=1e-6, atol=1e-7)
  jax.tree.map(
    lambda a, b: np.testing.assert_allclose(
      np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(b)))
    ),
    grad,
    ref_grad,
  )


@pytest.mark.parametrize(
  "horizon, aggregation", [(1, "segment"), (2, "dense")], ids=["1-segment", "2-dense"]
)
def test_split_call_is_the_same_function(chain, horizon, aggregation):
  """GNN(x_state, x_action), the call the causal weights differentiate, equals the literal GNN in its
  outputs and in its gradients w.r.t. the actions and the params, and does less work for the former.
  Each horizon and each aggregation once (the literal test above covers horizon 2 with both)."""
  cfg = dataclasses.replace(SMALL, horizon=horizon, layers=3)
  graph = _graph(chain.spec, chain.true_adjacency())
  model, topo = (
    build_model(graph, cfg).clone(aggregation=aggregation),
    build_topology(graph, cfg.horizon),
  )
  ns = graph.n_state
  x = jax.random.normal(jax.random.PRNGKey(0), (32, ns + graph.n_action))
  leaves, tree = jax.tree.flatten(model.init(jax.random.PRNGKey(1), x[:1])["params"])
  keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
  params = jax.tree.unflatten(
    tree, [a + 0.1 * jax.random.normal(k, a.shape) for a, k in zip(leaves, keys)]
  )

  def split(p, a):
    return model.apply({"params": p}, x[:, :ns], a)[0]

  def literal(p, a):
    return _literal_gnn(topo, p, jnp.concatenate([x[:, :ns], a], axis=1), cfg.layers, False)[0]

  def joint(p, a):
    return model.apply({"params": p}, jnp.concatenate([x[:, :ns], a], axis=1))[0]

  a = x[:, ns:]
  loss = lambda f: lambda p, a: jnp.sum(f(p, a) ** 2)  # noqa: E731
  for f_ref in (literal, joint):
    np.testing.assert_allclose(
      np.asarray(jax.jit(split)(params, a)),
      np.asarray(jax.jit(f_ref)(params, a)),
      rtol=1e-5,
      atol=1e-6,
    )
    g, g_ref = (jax.jit(jax.grad(loss(f), argnums=(0, 1)))(params, a) for f in (split, f_ref))
    jax.tree.map(
      lambda u, v: np.testing.assert_allclose(
        np.asarray(u), np.asarray(v), rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(v)))
      ),
      g,
      g_ref,
    )
  flops = [
    jax.jit(jax.grad(loss(f), argnums=1)).lower(params, a).cost_analysis()["flops"]
    for f in (split, joint)
  ]
  assert flops[0] < flops[1], flops  # the action-independent nodes are not differentiated


def test_weight_functions_use_the_split_call(fitted_gnn):
  """weight_vector_fn (split by default) equals the joint evaluation; a gated GNN cannot be split."""
  from c2net_jax.ncm import make_predict_fn, make_weight_vector_fn

  ns = fitted_gnn.graph.n_state
  obs = jnp.asarray(np.linspace(-1, 1, ns), jnp.float32)
  mix = jnp.asarray([1.0, -0.5])
  c = [
    jax.jit(make_weight_vector_fn(fitted_gnn.model, fitted_gnn.normalizer, ns, split=s))(
      fitted_gnn.params, obs, mix
    )
    for s in (None, False)
  ]
  assert np.abs(np.asarray(c[1])).max() > 0
  np.testing.assert_allclose(np.asarray(c[0]), np.asarray(c[1]), rtol=1e-5, atol=1e-6)
  gated = build_model(fitted_gnn.graph, dataclasses.replace(SMALL, state_conditioned=True))
  with pytest.raises(ValueError, match="ungated"):
    make_predict_fn(gated, fitted_gnn.normalizer, split=True)


def test_batch_weight_vector_equals_per_state(fitted_gnn):
  """The batched call (one VJP for all states) equals the per-state VJP vmapped over the states, at the
  mean action and at given actions."""
  from c2net_jax.ncm import make_batch_weight_vector_fn

  ns, na = fitted_gnn.graph.n_state, len(fitted_gnn.graph.action_names)
  obs = jax.random.normal(jax.random.PRNGKey(3), (6, ns))
  acts = jax.random.uniform(jax.random.PRNGKey(4), (6, na), minval=-1, maxval=1)
  mix = jnp.asarray([1.0, -0.5])
  per_state = jax.jit(jax.vmap(fitted_gnn.weight_vector_fn, in_axes=(None, 0, None, 0)))
  ref = np.asarray(
    per_state(
      fitted_gnn.params,
      obs,
      mix,
      jnp.broadcast_to(jnp.asarray(fitted_gnn.normalizer.x_mean[ns:]), (6, na)),
    )
  )
  assert np.abs(ref).max() > 0 and not np.allclose(ref[0], ref[1])  # state-dependent
  for split in (None, False):
    batch = jax.jit(
      make_batch_weight_vector_fn(fitted_gnn.model, fitted_gnn.normalizer, ns, split=split)
    )
    np.testing.assert_allclose(
      np.asarray(batch(fitted_gnn.params, obs, mix)), ref, rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
      np.asarray(batch(fitted_gnn.params, obs, mix, acts)),
      np.asarray(per_state(fitted_gnn.params, obs, mix, acts)),
      rtol=1e-5,
      atol=1e-6,
    )


def _assert_batched_state_rollout_equals_per_env(chain, source) -> None:
  """Mode state through `rollout_for` (one batched weight call for all envs) against the per-env
  weight call inside the vmapped step, for `source` (a FittedNCM or a WeightHead); the correction acts."""
  from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout, rollout_for, run_arms

  spec = chain.spec
  policy = lambda params, obs, key: jnp.clip(0.5 * jnp.tanh(obs[: spec.action_size]) + 0.2, -1, 1)  # noqa: E731
  cfg = EvalConfig(num_envs=6, num_steps=30, mode="state")
  res = [
    run_arms(
      r,
      None,
      np.zeros((spec.action_size, spec.num_rewards)),
      source.params,
      [0.0, 1.0],
      [1.0, 0.5],
      jax.random.PRNGKey(2),
    )[0]
    for r in (
      rollout_for(chain, policy, spec, cfg, source),
      make_paired_rollout(chain, policy, spec, cfg, weight_vector_fn=source.weight_vector_fn),
    )
  ]
  assert np.abs(res[0]["mean_gain"][1] - 1).max() > 1e-3
  for k in ("returns", "mean_gain", "mean_abs_action"):
    np.testing.assert_allclose(res[0][k], res[1][k], rtol=1e-5, atol=1e-5)


def test_state_mode_rollout_batched_equals_per_env(chain, fitted_gnn):
  """Mode state's batched weight call (all envs at once, `rollout_for`'s choice) gives the rollout of the
  per-env VJP inside the vmapped step."""
  _assert_batched_state_rollout_equals_per_env(chain, fitted_gnn)


def test_ensemble_weights_are_member_mean(fitted_gnn):
  assert fitted_gnn.seeds == 2 and fitted_gnn.curve["loss"].shape == (2, SMALL.epochs)
  obs = jnp.zeros(fitted_gnn.graph.n_state)
  members = [
    fitted_gnn.member_weights_fn(jax.tree.map(lambda a: a[i], fitted_gnn.params), obs)
    for i in range(2)
  ]
  np.testing.assert_allclose(
    fitted_gnn.weights(obs), np.mean(members, axis=0), rtol=1e-5, atol=1e-6
  )


def test_weight_vector_equals_weights_times_mix(fitted_gnn):
  """The one-VJP vector the state-mode rollout uses equals W(s) @ mix (and at a given action too)."""
  n_state, n_act = fitted_gnn.graph.n_state, len(fitted_gnn.graph.action_names)
  obs = jnp.asarray(np.linspace(-1, 1, n_state), jnp.float32)
  mix = jnp.asarray([1.0, -0.5])
  for action in (None, jnp.full(n_act, 0.3)):
    W = jax.jit(fitted_gnn.weights_fn)(fitted_gnn.params, obs, action)
    c = jax.jit(fitted_gnn.weight_vector_fn)(fitted_gnn.params, obs, mix, action)
    assert np.abs(np.asarray(W)).max() > 0
    np.testing.assert_allclose(np.asarray(c), np.asarray(W @ mix), rtol=1e-5, atol=1e-6)


def test_graph_without_action_reward_path_is_rejected(chain, short_data):
  adj = chain.true_adjacency().copy()
  n = chain.spec.obs_size
  adj[n:, n:] = False  # no action -> reward edge; actions still drive next states
  from c2net_jax.ncm import NoActionRewardPath

  with pytest.raises(
    NoActionRewardPath, match="no path from any action to any reward within horizon 1"
  ):
    fit_ncm(short_data, _graph(chain.spec, adj), SMALL)
  adj[n:, :] = False
  with pytest.raises(ValueError, match="no path from any action"):
    build_model(_graph(chain.spec, adj), dataclasses.replace(SMALL, horizon=2))
  # With horizon 2 the action -> state -> reward chain is a path.
  adj2 = chain.true_adjacency().copy()
  adj2[n:, n:] = False
  build_model(_graph(chain.spec, adj2), dataclasses.replace(SMALL, horizon=2))


@pytest.mark.parametrize("model", ["attention", "mlp"])
def test_baselines_share_the_interface(chain, short_data, model):
  f = fit_ncm(
    short_data.subset(np.arange(3000)),
    _graph(chain.spec, chain.true_adjacency()),
    dataclasses.replace(SMALL, model=model, epochs=2),
  )
  assert f.precomputed_weights.shape == (chain.action_size, 2)
  assert f.edge_weights.shape == (chain.spec.obs_size + chain.action_size, chain.spec.obs_size + 2)
  assert np.all(f.edge_weights[~chain.true_adjacency()] == 0)
  assert np.isfinite(f.weights(np.zeros(chain.observation_size))).all()


def test_save_load_round_trip(tmp_path, fitted_gnn):
  fitted_gnn.save(tmp_path / "ncm")
  loaded = FittedNCM.load(tmp_path / "ncm")
  assert loaded.config == fitted_gnn.config
  np.testing.assert_array_equal(loaded.graph.adjacency, fitted_gnn.graph.adjacency)
  np.testing.assert_allclose(loaded.precomputed_weights, fitted_gnn.precomputed_weights)
  obs = jnp.asarray(np.linspace(-1, 1, fitted_gnn.graph.n_state), jnp.float32)
  w0 = jax.jit(fitted_gnn.weights_fn)(fitted_gnn.params, obs)
  w1 = jax.jit(loaded.weights_fn)(loaded.params, obs)
  np.testing.assert_allclose(np.asarray(w0), np.asarray(w1), rtol=1e-6, atol=1e-7)
  with pytest.raises(FileNotFoundError):
    FittedNCM.load(tmp_path / "missing")


# --- the distilled weight head (c2net_jax.ncm.head) ----------------------------------------------


@pytest.fixture(scope="module")
def weight_head(fitted_gnn, short_data):
  from c2net_jax.ncm.head import HeadConfig, distill_weight_head

  return distill_weight_head(
    fitted_gnn, short_data, HeadConfig(hidden=(64, 64), steps=1500, states=4096)
  )


def test_weight_head_captures_state_dependence(fitted_gnn, short_data, weight_head):
  """The head explains part of W(s)'s variation over held-out states (the constant mean W scores 0)
  and its error is below that variation; its interface agrees with itself (vector = W @ mix)."""
  from c2net_jax.ncm.head import exact_state_weights, fidelity

  fid = weight_head.fidelity
  assert fid["r2_state"] > 0.3 and fid["rel_error"] < fid["state_variation"], fid
  obs = short_data.obs[-64:]  # recomputed outside the distiller
  exact = exact_state_weights(fitted_gnn, obs)
  mix = jnp.asarray([1.0, -0.5])
  head_w = np.stack(
    [np.asarray(jax.jit(weight_head.weights_fn)(weight_head.params, jnp.asarray(o))) for o in obs]
  )
  assert fidelity(head_w, exact, exact.mean(0))["rel_error"] < 0.2
  np.testing.assert_allclose(
    np.asarray(
      jax.jit(weight_head.batch_weight_vector_fn)(weight_head.params, jnp.asarray(obs), mix)
    ),
    head_w @ np.asarray(mix),
    rtol=1e-5,
    atol=1e-6,
  )
  with pytest.raises(ValueError, match="mean action"):
    weight_head.weights_fn(
      weight_head.params, jnp.asarray(obs[0]), jnp.zeros(len(fitted_gnn.graph.action_names))
    )


def test_weight_head_exact_targets_match_ncm_jacobian(fitted_gnn, short_data):
  from c2net_jax.ncm.head import exact_state_weights

  obs = short_data.obs[:5]
  ref = np.stack([fitted_gnn.weights(o) for o in obs])
  np.testing.assert_allclose(
    exact_state_weights(fitted_gnn, obs, chunk=2), ref, rtol=1e-5, atol=1e-6
  )


def test_weight_head_save_load_and_rollout(chain, weight_head, tmp_path):
  """A saved head loads to the same function, and drives mode state through `rollout_for` like the
  per-env path does."""
  from c2net_jax.ncm.head import WeightHead

  loaded = WeightHead.load(weight_head.save(tmp_path / "head"))
  obs = jnp.linspace(-1, 1, chain.spec.obs_size)
  np.testing.assert_array_equal(
    np.asarray(loaded.weights_fn(loaded.params, obs)),
    np.asarray(weight_head.weights_fn(weight_head.params, obs)),
  )
  assert loaded.fidelity == weight_head.fidelity and loaded.config == weight_head.config
  _assert_batched_state_rollout_equals_per_env(chain, loaded)
  with pytest.raises(FileNotFoundError, match="no weight head"):
    WeightHead.load(tmp_path / "missing")


def test_head_config_is_checked():
  from c2net_jax.ncm.head import HeadConfig

  for bad in (dict(hidden=()), dict(steps=0), dict(val_fraction=1.0), dict(lr=0.0)):
    with pytest.raises(ValueError):
      HeadConfig(**bad)
  assert HeadConfig.from_dict(HeadConfig(hidden=(8, 4)).to_dict()) == HeadConfig(hidden=(8, 4))


def test_distil_command_writes_a_head(fitted_gnn, short_data, tmp_path, capsys):
  """`c2net distil` on a saved NCM and dataset writes a loadable head and prints its fidelity."""
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app
  from c2net_jax.ncm.head import WeightHead

  fitted_gnn.save(tmp_path / "ncm")
  short_data.save(tmp_path / "data.npz")
  argv = [
    "distil",
    "--ncm",
    str(tmp_path / "ncm"),
    "--data",
    str(tmp_path / "data.npz"),
    "--out",
    str(tmp_path / "head"),
    "--hidden",
    "32,32",
    "--steps",
    "300",
    "--states",
    "1024",
  ]
  assert run_app(app, argv) == 0
  head = WeightHead.load(tmp_path / "head")
  assert (
    head.config.hidden == (32, 32)
    and head.config.steps == 300
    and head.meta["n_train_states"] + head.meta["n_val_states"] == 1024
  )
  assert head.meta["action_names"] == list(fitted_gnn.graph.action_names)
  assert f"held-out r2_state {head.fidelity['r2_state']:.3f}" in capsys.readouterr().out


def test_gain_weighting_recovers_the_oracle_signs(chain, fitted_gnn):
  """On causal_chain, the 'gain' weighting c = a * (W m) from the fitted NCM has the sign of the one from
  the true action influence (the oracle) on every dimension with an effect, for policies of known
  sub-optimality: timid (the optimal direction, small), wrong-signed and optimal."""
  from c2net_jax.evaluate import correct

  truth = chain.true_action_influence()
  roles = np.asarray(chain.action_roles)
  optimal = np.where(roles == "help", 1.0, np.where(roles == "harm", -1.0, 0.0)).astype(np.float32)
  mix = np.ones(truth.shape[1], np.float32)
  for action in (0.3 * optimal, -0.5 * optimal, optimal):
    oracle = np.asarray(correct.causal_weight_vector(truth, mix, action, "gain"))
    learned = np.asarray(
      correct.causal_weight_vector(fitted_gnn.precomputed_weights, mix, action, "gain")
    )
    active = roles != "idle"
    np.testing.assert_array_equal(np.sign(learned[active]), np.sign(oracle[active]))
    assert np.all(oracle[~active] == 0) and np.allclose(learned[~active], 0)
    # "effect" has the oracle's signs too, but they ignore the policy: the timid policy's harmful
    # dimension (driven the right way) gets a negative weight and is damped.
  effect = np.asarray(
    correct.causal_weight_vector(fitted_gnn.precomputed_weights, mix, 0.3 * optimal, "effect")
  )
  assert effect[roles == "harm"].max() < 0
