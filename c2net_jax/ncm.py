"""Stage `fit`: the neural causal model (NCM) that turns a discovered graph into causal weights W.

The NCM predicts the long-term return of every reward component from (s_t, a_t) through the discovered
`CausalGraph`, and W[j, k] = how much action j moves the predicted return of component k.

Models (`NCMConfig.model`):

* `gnn` (C2-Net's GNN-NCM). The graph is unrolled over `horizon` H steps: nodes are the states
  s_t..s_t+H, the actions a_t..a_t+H-1 and the rewards r_t..r_t+H-1; each discovered edge j -> i is
  copied into every step (input j at step h -> output i at step h, where output `next_x` at step h
  *is* state node x at step h+1) and all copies share one parameter. Only s_t and a_t are observed:
  future actions enter at their dataset mean (standardised value 0), because the Monte Carlo target
  already averages over the behaviour policy's future actions; future states and rewards are latent.
  Node v starts as h_v = value_v * p_var(v) + e_var(v) + e_step(v): a per-variable linear projection of
  its scalar (standardised) value into the shared hidden space, a learned per-variable embedding and a
  step embedding (unobserved nodes have value 0). `layers` rounds of message passing follow, along the
  causal direction only: m_e = omega_e * Dense_l(h_src), h_v <- ReLU(Dense'_l(h_v) + sum_e m_e / sqrt(indeg v))
  (aggregation with segment_sum over static senders/receivers, no padding, or off-CPU as one contraction
  with the round's weighted adjacency, the same sum in fewer bytes: `GNN.aggregation`; only the nodes and messages
  that the readout depends on are computed, and the first round's Dense layers in factored form, see
  `GNN`: the same function, in 0.45x the FLOPs of a training step that evaluates every node in every
  round on causal_chain at hidden 128). omega_e is the
  edge's learnable causal weight w_e (init `edge_init` = 0.1: Adam moves a parameter by about lr per
  step whatever its gradient, so a small start lets the L1 term take an unneeded edge to 0 within a
  few hundred steps, where from 1 it would take thousands); with `state_conditioned` it is w_e * 2 sigmoid(MLP([h0_src,
  h0_dst])) (the MLP's last layer starts at 0, so the gate starts at 1 and |omega_e| <= 2 |w_e|, which
  keeps the L1 penalty on w_e meaningful). The readout MLP scores the concatenated final embeddings of
  every reward node and of the step-H state nodes and outputs one return per reward component.
  Requires layers >= horizon so a_t can reach the last step.
* `attention` (baseline, after Yu et al., IJCAI 2023, "Explainable RL via a causal world model"): each
  output node attends over its candidate parents; its query is its embedding plus an encoding of the
  action vector (action-queried), keys/values come from the parents' embeddings. The attention weights
  are the causal weights. They sum to 1 per output, so an L1 penalty would be constant: `lambda_sparse`
  multiplies their mean entropy instead (which favours few parents).
* `mlp` (baseline): an MLP scores every candidate edge from the two endpoint embeddings (from the source
  value too when `state_conditioned`) into a gate in (0, 1); each output's embedding is an MLP of its
  gated parent values and its own embedding; no message passing. `lambda_sparse` multiplies sum(gates).
  The baselines are one-step models (horizon must be 1). Both use the same readout, loss and training.

Loss: MSE between predicted and Monte Carlo returns (both standardised per component, so components of
different scale weigh equally) + lambda_sparse * the sparsity term above. AdamW (`weight_decay` on all
parameters) keeps the scale that an edge weight could hand to the next linear layer from escaping the
L1 penalty for free. Inputs are standardised with the training-set mean/std.

Mixed precision (`NCMConfig.train_dtype="bfloat16"`, gnn only): while training, the GNN's node arrays,
messages and readout are computed in bfloat16 with float32 parameters, optimizer and loss, which halves
the bytes that bound a GPU training step; validation, predictions and W are computed in float32.

Training is one jitted function: `lax.scan` over epochs, each a `lax.scan` over shuffled minibatches
(the remainder of an epoch is dropped); `jax.vmap` over PRNG keys (and lambda_sparse / lr) trains an
ensemble in one call. `fit_ncm` holds out `val_fraction` of the episodes for the validation curve.

Mapping rule (what the correction stage reads): W[j, k](s) = d E[G_k | s, a] / d a_j, the gradient of
the predicted (de-standardised) return of component k w.r.t. action j, in return units per action
unit, averaged over the ensemble members. It is signed: raising a helpful action raises the predicted
return (W > 0), raising a harmful one lowers it (W < 0); an action without a path to the outputs in
the graph gets exactly 0. `weights_fn(params, obs)` evaluates it at the behaviour policy's mean action
(pass `action` to evaluate elsewhere); `precomputed_weights` is the average marginal effect: W at each
transition's own (s_t, a_t), averaged over (a random subset of `weight_samples` rows of) the training
data. `edge_weights[j, i]` is each model's edge strength (|omega|, attention weight or gate; always >= 0)
averaged over the same rows and the ensemble; `ncm_eval` normalises it per output. The weight
functions call an ungated GNN split (`GNN.__call__`): the same function, whose derivative w.r.t. the
actions then skips every node that does not depend on them (humanoid smoke graph, hidden 128, 4096
states: 0.75x the FLOPs, 1.7x faster on the CPU; `benchmarks/state_weight_cost.py`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import jraph
import numpy as np
import optax

from c2net_jax import storage
from c2net_jax.data import Transitions
from c2net_jax.graph import CausalGraph

MODELS = ("gnn", "attention", "mlp")
TRAIN_DTYPES = (
  "float32",
  "bfloat16",
)  # NCMConfig.train_dtype: the GNN's activations while it trains


@dataclasses.dataclass(frozen=True)
class NCMConfig:
  """Options of the NCM and its training (see the module docstring for what each one means)."""

  model: str = "gnn"
  hidden: int = 128
  layers: int = 3
  horizon: int = 1
  state_conditioned: bool = False
  gate_hidden: int = 16
  edge_init: float = 0.1
  lambda_sparse: float = 1e-3
  lr: float = 1e-3
  weight_decay: float = 1e-4
  epochs: int = 30
  batch_size: int = 256
  val_fraction: float = 0.1
  weight_samples: int | None = 4096
  seed: int = 0
  train_dtype: str = "float32"

  def __post_init__(self):
    if self.model not in MODELS:
      raise ValueError(f"NCM model must be one of {MODELS}, got {self.model!r}")
    for name in ("hidden", "layers", "horizon", "gate_hidden", "epochs", "batch_size"):
      if getattr(self, name) < 1:
        raise ValueError(f"NCMConfig.{name} must be >= 1")
    if self.model != "gnn" and self.horizon != 1:
      raise ValueError(f"the {self.model} baseline is a one-step model: horizon must be 1")
    if self.model == "gnn" and self.layers < self.horizon:
      raise ValueError(f"gnn needs layers >= horizon (messages from a_t need {self.horizon} hops)")
    if self.lambda_sparse < 0 or self.lr <= 0 or self.weight_decay < 0:
      raise ValueError("NCMConfig needs lambda_sparse >= 0, lr > 0, weight_decay >= 0")
    if not 0.0 <= self.val_fraction < 1.0:
      raise ValueError("NCMConfig.val_fraction must be in [0, 1)")
    if self.weight_samples is not None and self.weight_samples < 1:
      raise ValueError("NCMConfig.weight_samples must be >= 1 or None")
    if self.train_dtype not in TRAIN_DTYPES:
      raise ValueError(
        f"NCMConfig.train_dtype must be one of {TRAIN_DTYPES}, got {self.train_dtype!r}"
      )
    if self.train_dtype != "float32" and self.model != "gnn":
      raise ValueError(
        f"train_dtype {self.train_dtype!r} is implemented for the gnn model only, not {self.model!r}"
      )

  def to_dict(self) -> dict[str, Any]:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "NCMConfig":
    known = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in d.items() if k in known})


# --- the unrolled graph ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Topology:
  """The static, H-step unrolled graph (tuples so that modules holding it stay hashable).

  Node kinds per step: states 0..H, actions and rewards 0..H-1. `base_src/base_dst` are the graph's
  edges (input j -> output i); unrolled edge e copies base edge `base_edge[e]`, step-0 copies first.
  """

  n_state: int
  n_action: int
  n_reward: int
  horizon: int
  base_src: tuple[int, ...]
  base_dst: tuple[int, ...]
  senders: tuple[int, ...]
  receivers: tuple[int, ...]
  base_edge: tuple[int, ...]
  node_var: tuple[int, ...]
  node_step: tuple[int, ...]
  node_input: tuple[int, ...]
  readout: tuple[int, ...]
  in_norm: tuple[float, ...]
  adjacency: tuple[tuple[bool, ...], ...]

  @property
  def n_nodes(self) -> int:
    return len(self.node_var)

  @property
  def n_base(self) -> int:
    return len(self.base_src)

  @property
  def n_vars(self) -> int:
    return self.n_state + self.n_action + self.n_reward


def build_topology(graph: CausalGraph, horizon: int = 1) -> Topology:
  """Unrolls `graph` over `horizon` steps; a ValueError if no action reaches a reward node."""
  ns, na, nr = graph.n_state, graph.n_action, graph.n_reward
  adj = np.asarray(graph.adjacency, bool)
  nodes: list[tuple[str, int, int]] = [("s", i, h) for h in range(horizon + 1) for i in range(ns)]
  nodes += [("a", j, h) for h in range(horizon) for j in range(na)]
  nodes += [("r", k, h) for h in range(horizon) for k in range(nr)]
  index = {n: v for v, n in enumerate(nodes)}
  var = {"s": 0, "a": ns, "r": ns + na}
  base_src, base_dst = (tuple(int(x) for x in a) for a in np.nonzero(adj))
  senders, receivers, base_edge = [], [], []
  for h in range(horizon):
    for e, (j, i) in enumerate(zip(base_src, base_dst)):
      senders.append(index[("s", j, h)] if j < ns else index[("a", j - ns, h)])
      receivers.append(index[("s", i, h + 1)] if i < ns else index[("r", i - ns, h)])
      base_edge.append(e)
  indeg = (
    np.bincount(np.asarray(receivers, np.int64), minlength=len(nodes))
    if receivers
    else np.zeros(len(nodes))
  )
  topo = Topology(
    n_state=ns,
    n_action=na,
    n_reward=nr,
    horizon=horizon,
    base_src=base_src,
    base_dst=base_dst,
    senders=tuple(senders),
    receivers=tuple(receivers),
    base_edge=tuple(base_edge),
    node_var=tuple(var[k] + i for k, i, _ in nodes),
    node_step=tuple(h for _, _, h in nodes),
    node_input=tuple(
      (i if k == "s" else ns + i) if h == 0 and k in "sa" else -1 for k, i, h in nodes
    ),
    readout=tuple(index[("r", k, h)] for h in range(horizon) for k in range(nr))
    + tuple(index[("s", i, horizon)] for i in range(ns)),
    in_norm=tuple(float(1.0 / math.sqrt(max(d, 1))) for d in indeg),
    adjacency=tuple(tuple(bool(b) for b in row) for row in adj),
  )
  _check_action_reward_path(graph, topo, nodes, index)
  return topo


def _check_action_reward_path(graph: CausalGraph, topo: Topology, nodes, index) -> None:
  children: dict[int, list[int]] = {}
  for s, r in zip(topo.senders, topo.receivers):
    children.setdefault(s, []).append(r)
  frontier = [index[("a", j, 0)] for j in range(topo.n_action)]
  seen = set(frontier)
  while frontier:
    frontier = [c for v in frontier for c in children.get(v, []) if c not in seen]
    seen.update(frontier)
  if not any(nodes[v][0] == "r" for v in seen):
    raise ValueError(
      f"the causal graph has no path from any action to any reward within horizon {topo.horizon} "
      f"(direct action->reward edges, or action->state->...->reward chains of at most {topo.horizon} steps): "
      f"the NCM could not attribute any return to an action. Actions: {list(graph.action_names)}, "
      f"rewards: {list(graph.reward_names)}; check the discovered graph or raise the horizon."
    )


# --- models -----------------------------------------------------------------------------------------


class Readout(nn.Module):
  """MLP from the concatenated output embeddings to one (standardised) return per reward component."""

  hidden: int
  n_out: int
  dtype: Any = None  # computation dtype (None: the inputs'); the output is float32

  @nn.compact
  def __call__(self, z):
    z = nn.relu(nn.Dense(self.hidden, dtype=self.dtype)(z))
    z = nn.relu(nn.Dense(self.hidden, dtype=self.dtype)(z))
    return nn.Dense(self.n_out, dtype=self.dtype)(z).astype(jnp.float32)


@dataclasses.dataclass(frozen=True)
class _Round:
  """The static indices of one message-passing round, restricted to the nodes it must compute.

  The round updates the first `n_out` of the previous round's nodes (positions, see `_schedule`); it
  needs messages from `senders` only (positions in the previous round, unique), and sums edge `e`
  (unrolled edge `edges[e]`) from message `edge_sender[e]` into position `edge_receiver[e]` (sorted).
  """

  n_out: int
  senders: np.ndarray
  edges: np.ndarray
  edge_sender: np.ndarray
  edge_receiver: np.ndarray
  norm: np.ndarray


@functools.lru_cache(maxsize=64)
def _schedule(topo: Topology, layers: int) -> tuple[np.ndarray, tuple[_Round, ...]]:
  """(order, rounds): which nodes each of the `layers` rounds must compute for the readout.

  A node's embedding after round l is needed iff it is read out (l = layers), or is needed after
  round l + 1 (its self term), or sends a message into a node needed after round l + 1. These sets
  shrink with l, so with the nodes ordered by the last round they are needed in (`order`: node ids by
  position, the read-out nodes first and in readout order) each round's nodes are a prefix of the
  previous round's. Nodes in no set (an action without edges) are never computed; no output depends
  on them. Edges into the round's nodes are sorted by receiver.
  """
  snd, rcv = np.asarray(topo.senders, np.int64), np.asarray(topo.receivers, np.int64)
  if len(rcv) and np.any(np.asarray(topo.node_input)[rcv] >= 0):
    raise AssertionError("an observed node receives messages")  # build_topology never does this
  needed = [set()] * layers + [set(topo.readout)]
  for layer in range(layers, 0, -1):
    needed[layer - 1] = needed[layer] | {int(s) for s, r in zip(snd, rcv) if r in needed[layer]}
  last = {v: max(layer for layer in range(layers + 1) if v in needed[layer]) for v in needed[0]}
  order = list(topo.readout) + sorted(set(last) - set(topo.readout), key=lambda v: (-last[v], v))
  pos = np.full(topo.n_nodes, -1, np.int64)
  pos[order] = np.arange(len(order))
  in_norm = np.asarray(topo.in_norm, np.float32)
  rounds = []
  for layer in range(1, layers + 1):
    n_out = len(needed[layer])
    edges = (
      np.nonzero((pos[rcv] >= 0) & (pos[rcv] < n_out))[0] if len(rcv) else np.zeros(0, np.int64)
    )
    edges = edges[np.argsort(pos[rcv[edges]], kind="stable")]
    senders, edge_sender = np.unique(pos[snd[edges]], return_inverse=True)
    rounds.append(
      _Round(
        n_out=n_out,
        senders=senders.astype(np.int32),
        edges=edges.astype(np.int32),
        edge_sender=edge_sender.reshape(-1).astype(np.int32),
        edge_receiver=pos[rcv[edges]].astype(np.int32),
        norm=in_norm[np.asarray(order[:n_out], np.int64)][:, None, None],
      )
    )
  return np.asarray(order, np.int32), tuple(rounds)


@dataclasses.dataclass(frozen=True)
class _SplitRound:
  """One round of `_schedule` with its nodes split into group 0 (depends on the step-0 actions) and
  group 1 (does not). `k_out[g]`: the round updates the first k_out[g] nodes of group g; `senders[g]`:
  the group-g nodes (indices in the group) that send; `parts[(g_recv, g_send)]` = (round edge indices,
  sender index in `senders[g_send]`, receiver index in group g_recv) for the edge classes (0, 0),
  (0, 1), (1, 1) (a node that hears an action-dependent node depends on the actions itself)."""

  k_out: tuple[int, int]
  senders: tuple[np.ndarray, np.ndarray]
  parts: dict
  norm: tuple[np.ndarray, np.ndarray]


@functools.lru_cache(maxsize=64)
def _split_schedule(
  topo: Topology, layers: int
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[_SplitRound, ...], np.ndarray]:
  """`_schedule` with every round's nodes split by whether they depend on the step-0 actions.

  Returns (node ids of each group in position order, the rounds, `readout`: the index of each
  read-out node in the concatenation [group 0 nodes, group 1 nodes] of the last round). Group 0 is
  the step-0 action nodes and their descendants in the unrolled graph; every other node's embedding
  is a function of the state alone. See `GNN` (the split evaluation).
  """
  order, rounds = _schedule(topo, layers)
  inp = np.asarray(topo.node_input)
  dep_node = inp >= topo.n_state  # the step-0 action nodes
  children: dict[int, list[int]] = {}
  for snd, rcv in zip(topo.senders, topo.receivers):
    children.setdefault(snd, []).append(rcv)
  frontier = list(np.nonzero(dep_node)[0])
  while frontier:
    frontier = [c for v in frontier for c in children.get(int(v), []) if not dep_node[c]]
    dep_node[frontier] = True
  if np.any(dep_node & (inp >= 0) & (inp < topo.n_state)):
    raise AssertionError(
      "an observed state node depends on the actions"
    )  # observed nodes receive nothing
  group = np.where(dep_node[order], 0, 1)  # per position
  rank = np.zeros(len(order), np.int64)  # a position's index within its group
  for g in (0, 1):
    rank[group == g] = np.arange(int(np.sum(group == g)))
  split = []
  for r in rounds:
    k_out = tuple(int(np.sum(group[: r.n_out] == g)) for g in (0, 1))
    send_pos = [r.senders[group[r.senders] == g] for g in (0, 1)]
    e_send = r.senders[r.edge_sender]
    g_send, g_recv = group[e_send], group[r.edge_receiver]
    if np.any((g_recv == 1) & (g_send == 0)):
      raise AssertionError("an action-independent node hears an action-dependent one")
    parts = {}
    for gr, gs in ((0, 0), (0, 1), (1, 1)):
      e = np.nonzero((g_recv == gr) & (g_send == gs))[0]
      parts[(gr, gs)] = (
        e.astype(np.int32),
        np.searchsorted(send_pos[gs], e_send[e]).astype(np.int32),
        rank[r.edge_receiver[e]].astype(np.int32),
      )
    out_pos = [np.nonzero(group[: r.n_out] == g)[0] for g in (0, 1)]
    split.append(
      _SplitRound(
        k_out=k_out,
        senders=tuple(rank[sp].astype(np.int32) for sp in send_pos),
        parts=parts,
        norm=tuple(r.norm[op] for op in out_pos),
      )
    )
  n_ro = rounds[-1].n_out
  readout = np.where(group[:n_ro] == 0, rank[:n_ro], split[-1].k_out[0] + rank[:n_ro]).astype(
    np.int32
  )
  ids = tuple(np.asarray(order)[group == g] for g in (0, 1))
  return ids, tuple(split), readout


def _rows(a: jax.Array, idx: np.ndarray) -> jax.Array:
  """a[idx] along axis 0 for static indices; a slice where they are a contiguous range."""
  if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
    return a[int(idx[0]) : int(idx[0]) + len(idx)]
  return a[idx]


def _message_passing(
  graph: jraph.GraphsTuple,
  msg: jax.Array,
  self_term: jax.Array,
  norm: np.ndarray,
  dense: bool = False,
) -> jraph.GraphsTuple:
  """One round: nodes <- ReLU(self_term + sum over in-edges of omega_e * msg[sender] / sqrt(indeg)).

  `graph` is the round's graph: its senders index the rows of `msg` (the nodes that send), its
  receivers (sorted) those of `self_term` (the nodes updated). The sum is `jax.ops.segment_sum`, which
  `jraph.segment_sum` aliases, called directly for its `mode` (the static indices are in bounds).

  `dense`: the same sum as one contraction with the round's weighted adjacency M[r, s] = sum of
  omega_e over the edges s -> r (built by a segment_sum of the E edge weights, a tiny array), so no
  per-edge [E, B, D] message is gathered, scaled and scattered (nor its gradient). It costs
  n_out * n_send * B * D multiply-adds against E * B * D, and reads and writes far fewer bytes: the
  better choice where bandwidth, not arithmetic, bounds the step (a GPU; `GNN.aggregation`).
  """
  agg = _aggregate(graph.edges, graph.senders, graph.receivers, msg, self_term.shape[0], dense)
  return graph._replace(nodes=nn.relu(self_term + agg * jnp.asarray(norm, agg.dtype)))


def _aggregate(
  omega: jax.Array,
  senders: np.ndarray,
  receivers: np.ndarray,
  msg: jax.Array,
  n: int,
  dense: bool,
  sorted_receivers: bool = True,
) -> jax.Array:
  """[n, B, D]: sum over edges e of omega_e * msg[senders[e]] into row receivers[e] (see `_message_passing`).

  Only rows up to the last receiver are summed (the rest are zero, padded): a round's nodes put the
  latent ones, which receive, before the observed ones, which never do.
  """
  n_sum = int(np.max(receivers)) + 1 if len(receivers) else 0
  omega = omega.astype(msg.dtype)
  if n_sum == 0:
    return jnp.zeros((n,) + msg.shape[1:], msg.dtype)
  if dense:
    n_send = msg.shape[0]
    flat = np.asarray(receivers, np.int64) * n_send + np.asarray(senders, np.int64)
    adj = jax.ops.segment_sum(omega, flat, n_sum * n_send).reshape(
      n_sum, n_send, -1
    )  # [r, s, 1 or B]
    agg = (
      jnp.einsum("rs,sbd->rbd", adj[..., 0], msg)
      if adj.shape[-1] == 1
      else jnp.einsum("rsb,sbd->rbd", adj, msg)
    )
  else:
    agg = jax.ops.segment_sum(
      msg[senders] * omega[..., None],
      receivers,
      n_sum,
      indices_are_sorted=sorted_receivers,
      mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS,
    )
  return agg if n_sum == n else jnp.pad(agg, ((0, n - n_sum),) + ((0, 0),) * (agg.ndim - 1))


class _RankOneDense(nn.Dense):
  """`nn.Dense` (same parameters, so the same init) of inputs that are rank one over the batch.

  Inputs x[n, b] = scale[n, b] * p[n] + c[n] -> [n, B, features] as scale * (p K) + (c K + bias): one
  [2n, D_in] matmul instead of an [n B, D_in] one; equal to nn.Dense(x) up to float rounding.
  """

  @nn.compact
  def __call__(self, p: jax.Array, c: jax.Array, scale: jax.Array) -> jax.Array:  # type: ignore[override]
    kernel = self.param("kernel", self.kernel_init, (p.shape[-1], self.features), self.param_dtype)
    bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
    y = jax.lax.dot_general(
      jnp.concatenate([p, c]), kernel, (((1,), (0,)), ((), ())), precision=self.precision
    )
    out = scale[..., None] * y[: p.shape[0], None] + (y[p.shape[0] :] + bias)[:, None]
    return out if self.dtype is None else out.astype(self.dtype)


_DENSE_FILL = (
  64  # GNN.aggregation "auto": a round sums densely while n_sum * n_send <= this * its edges
)


def _dense_pays(receivers: np.ndarray, n_send: int, n_edges: int) -> bool:
  """`auto`'s rule: the summed adjacency (rows up to the last receiver, see `_aggregate`) x senders is
  at most _DENSE_FILL times the edge list."""
  return n_edges > 0 and (int(np.max(receivers)) + 1) * n_send <= _DENSE_FILL * n_edges


class GNN(nn.Module):
  """GNN-NCM over the unrolled graph; node arrays are laid out [node, batch, hidden].

  Computed as the module docstring's message passing, restricted to what the readout depends on (see
  `_schedule`): each round updates only the nodes that a later round or the readout reads and
  transforms only the nodes that send a message; the first round uses that every initial embedding
  is rank one over the batch (h_v = value_v * p_var(v) + e_var(v) + e_step(v)), so its Dense layers
  cost one [nodes, hidden] matmul instead of a [nodes * batch, hidden] one.
  """

  topo: Topology
  hidden: int
  layers: int
  state_conditioned: bool
  gate_hidden: int
  edge_init: float = 0.1
  # How each round sums its messages (`_message_passing`): "segment" (gather, scale, segment_sum per
  # edge), "dense" (one contraction with the round's weighted adjacency), or "auto": dense off-CPU
  # (GPU/TPU steps are bound by memory traffic, and the contraction moves far fewer bytes) for rounds
  # whose adjacency is not much larger than their edge list (n_sum * n_send <= _DENSE_FILL * E) and
  # when the edge weights are not state-gated (a gated adjacency has a batch axis); segment on CPUs,
  # where arithmetic bounds the step. The same function either way (up to float summation order) and
  # the same parameters.
  aggregation: str = "auto"
  # Computation dtype of the node arrays, messages and readout (None: float32). Parameters stay float32.
  # bfloat16 halves the bytes that bound a GPU training step (`NCMConfig.train_dtype`, training only).
  dtype: Any = None

  @nn.compact
  def __call__(self, x: jax.Array, x_action: jax.Array | None = None):
    """x [B, n_in] (standardised [s, a]) -> (returns [B, R], aux); or, split, x [B, n_state] and x_action [B, n_action].

    The split call is the same function of the same parameters, evaluated with the nodes that depend
    on the actions (the step-0 action nodes and their descendants) held apart from those that do not
    (`_split_schedule`). Differentiated w.r.t. the actions only, as the causal weights are, JAX then
    carries tangents for the action-dependent nodes alone: the state-only nodes and their messages are
    computed once, without the backward pass that the joint [node, batch, hidden] arrays would force
    on every node. Ungated edges only (a gate reads its sender's value, an action's included).
    """
    t, d = self.topo, self.hidden
    if self.aggregation not in ("auto", "segment", "dense"):
      raise ValueError(
        f"aggregation must be 'auto', 'segment' or 'dense', not {self.aggregation!r}"
      )
    auto_dense = (
      self.aggregation == "auto" and jax.default_backend() != "cpu" and not self.state_conditioned
    )
    b = x.shape[0]
    var, step, inp = (np.asarray(a) for a in (t.node_var, t.node_step, t.node_input))
    snd, rcv = np.asarray(t.senders, np.int32), np.asarray(t.receivers, np.int32)
    proj = self.param("value_proj", nn.initializers.normal(1.0), (t.n_vars, d))
    emb = self.param("var_embed", nn.initializers.normal(1.0), (t.n_vars, d))
    step_emb = self.param("step_embed", nn.initializers.normal(0.1), (t.horizon + 1, d))
    w = self.param("edge_weight", nn.initializers.constant(self.edge_init), (t.n_base,))
    if x_action is not None and self.state_conditioned:
      raise ValueError(
        "GNN: the split (state, action) call needs ungated edges (state_conditioned=False)"
      )
    p, c = proj[var], emb[var] + step_emb[step]
    omega = w[np.asarray(t.base_edge, np.int32)][:, None]  # [E, 1], or [E, B] when gated
    order, rounds = _schedule(t, self.layers)
    if x_action is not None:
      ids, split_rounds, readout = _split_schedule(t, self.layers)
      ia, ist = (
        inp[ids[0]] - t.n_state,
        inp[ids[1]],
      )  # group 0's observed nodes are actions, group 1's states
      vals = (
        jnp.where((ia >= 0)[:, None], x_action.T[np.clip(ia, 0, None)], 0.0),
        jnp.where((ist >= 0)[:, None], x.T[np.clip(ist, 0, None)], 0.0),
      )
      hs = None  # per group, the previous round's node embeddings [n_g, B, D]
      for layer, (r, sr) in enumerate(zip(rounds, split_rounds)):
        if layer == 0:  # rank one over the batch, per group
          upd, mes = (
            _RankOneDense(d, dtype=self.dtype, name="update_0"),
            _RankOneDense(d, dtype=self.dtype, name="message_0"),
          )
          factors = [(p[ids[g]], c[ids[g]], vals[g]) for g in (0, 1)]
          self_terms = [upd(*(f[: sr.k_out[g]] for f in factors[g])) for g in (0, 1)]
          msgs = [mes(*(f[sr.senders[g]] for f in factors[g])) for g in (0, 1)]
        else:
          upd, mes = (
            nn.Dense(d, dtype=self.dtype, name=f"update_{layer}"),
            nn.Dense(d, dtype=self.dtype, name=f"message_{layer}"),
          )
          self_terms = [upd(hs[g][: sr.k_out[g]]) for g in (0, 1)]
          msgs = [mes(_rows(hs[g], sr.senders[g])) for g in (0, 1)]
        om = omega[r.edges]
        new = []
        for g in (0, 1):
          agg = 0.0
          for gs in (0, 1):
            e, snd_g, rcv_g = sr.parts.get((g, gs), (np.zeros(0, np.int32),) * 3)
            if len(e):
              dense = self.aggregation == "dense" or (
                auto_dense and _dense_pays(rcv_g, len(sr.senders[gs]), len(e))
              )
              agg = agg + _aggregate(om[e], snd_g, rcv_g, msgs[gs], sr.k_out[g], dense)
          new.append(nn.relu(self_terms[g] + agg * jnp.asarray(sr.norm[g], self_terms[g].dtype)))
        hs = new
      nodes = jnp.concatenate(hs, axis=0)[readout]  # the read-out nodes, in readout order
    else:
      # Initial embeddings h_v = vals_v * p_v + c_v (vals [N, B] is 0 at unobserved nodes), kept factored.
      vals = jnp.where((inp >= 0)[:, None], x.T[np.maximum(inp, 0)], 0.0)
      if self.state_conditioned and len(snd):
        # [h_src, h_dst] is rank one too: receivers are never observed, so h_dst = c_dst.
        pair = _RankOneDense(self.gate_hidden, name="gate_hidden")(
          jnp.concatenate([p[snd], jnp.zeros((len(rcv), d))], axis=-1),
          jnp.concatenate([c[snd], c[rcv]], axis=-1),
          vals[snd],
        )
        gate = nn.Dense(1, kernel_init=nn.initializers.zeros, name="gate_out")(nn.relu(pair))[
          ..., 0
        ]
        omega = omega * 2.0 * nn.sigmoid(gate)
      nodes = None  # the previous round's node embeddings [n, B, D] (positions as in `order`)
      for layer, r in enumerate(rounds):
        graph = jraph.GraphsTuple(
          nodes=nodes,
          edges=omega[r.edges],
          senders=r.edge_sender,
          receivers=r.edge_receiver,
          globals=None,
          n_node=np.asarray([r.n_out]),
          n_edge=np.asarray([len(r.edges)]),
        )
        if layer == 0:  # h_v is rank one over the batch
          out, src = order[: r.n_out], order[r.senders]
          self_term = _RankOneDense(d, dtype=self.dtype, name="update_0")(p[out], c[out], vals[out])
          msg = _RankOneDense(d, dtype=self.dtype, name="message_0")(p[src], c[src], vals[src])
        else:
          self_term = nn.Dense(d, dtype=self.dtype, name=f"update_{layer}")(nodes[: r.n_out])
          msg = nn.Dense(d, dtype=self.dtype, name=f"message_{layer}")(_rows(nodes, r.senders))
        dense = self.aggregation == "dense" or (
          auto_dense and _dense_pays(r.edge_receiver, len(r.senders), len(r.edges))
        )
        nodes = _message_passing(graph, msg, self_term, r.norm, dense).nodes
    z = jnp.transpose(nodes, (1, 0, 2)).reshape(
      b, -1
    )  # the last round's nodes are the readout's, in order
    pred = Readout(d, t.n_reward, self.dtype)(z)
    strength = jnp.broadcast_to(jnp.abs(omega[: t.n_base]).T, (b, t.n_base))
    return pred, {"penalty": jnp.sum(jnp.abs(w)), "strength": strength}


def _input_embedding(module: nn.Module, x: jax.Array, n_in: int, d: int) -> jax.Array:
  proj = module.param("value_proj", nn.initializers.normal(1.0), (n_in, d))
  emb = module.param("input_embed", nn.initializers.normal(1.0), (n_in, d))
  return x[..., None] * proj + emb  # [B, n_in, D]


class Attention(nn.Module):
  """Action-queried attention world model: attention weights over candidate parents = causal weights."""

  topo: Topology
  hidden: int
  layers: int

  @nn.compact
  def __call__(self, x: jax.Array):
    t, d = self.topo, self.hidden
    mask = np.asarray(t.adjacency, bool).T  # [n_out, n_in]
    n_out, n_in = mask.shape
    h_in = _input_embedding(self, x, n_in, d)
    emb_out = self.param("output_embed", nn.initializers.normal(1.0), (n_out, d))
    a_enc = nn.Dense(d, name="action_encoder")(x[:, t.n_state :])
    q = nn.Dense(d, name="query")(emb_out[None] + a_enc[:, None])
    k, v = nn.Dense(d, name="key")(h_in), nn.Dense(d, name="value")(h_in)
    logits = jnp.where(mask, jnp.einsum("bod,bid->boi", q, k) / math.sqrt(d), -1e9)
    alpha = jax.nn.softmax(logits, axis=-1) * mask  # outputs without parents get all-zero weights
    ctx = jnp.einsum("boi,bid->bod", alpha, v)
    z = nn.relu(nn.Dense(d)(jnp.concatenate([ctx, jnp.broadcast_to(emb_out, ctx.shape)], axis=-1)))
    for _ in range(self.layers - 1):
      z = nn.relu(nn.Dense(d)(z))
    pred = Readout(d, t.n_reward)(z.reshape(x.shape[0], -1))
    entropy = -jnp.sum(alpha * jnp.log(alpha + 1e-12), axis=-1)
    src, dst = np.asarray(t.base_src, np.int32), np.asarray(t.base_dst, np.int32)
    return pred, {"penalty": jnp.mean(entropy), "strength": alpha[:, dst, src]}


class MLPScored(nn.Module):
  """MLP-scored world model: an MLP gates every candidate edge; outputs are MLPs of gated parents."""

  topo: Topology
  hidden: int
  layers: int
  state_conditioned: bool
  gate_hidden: int

  @nn.compact
  def __call__(self, x: jax.Array):
    t, d = self.topo, self.hidden
    mask = np.asarray(t.adjacency, bool)  # [n_in, n_out]
    n_in, n_out = mask.shape
    b = x.shape[0]
    emb_out = self.param("output_embed", nn.initializers.normal(1.0), (n_out, d))
    src = (
      _input_embedding(self, x, n_in, d)
      if self.state_conditioned
      else self.param("input_embed", nn.initializers.normal(1.0), (n_in, d))[None]
    )
    pair = jnp.concatenate(
      [
        jnp.broadcast_to(src[:, :, None], (src.shape[0], n_in, n_out, d)),
        jnp.broadcast_to(emb_out[None, None], (src.shape[0], n_in, n_out, d)),
      ],
      axis=-1,
    )
    score = nn.Dense(1, name="score_out")(
      nn.relu(nn.Dense(self.gate_hidden, name="score_hidden")(pair))
    )[..., 0]
    gate = jnp.broadcast_to(nn.sigmoid(score) * mask, (b, n_in, n_out))
    gated = jnp.swapaxes(x[:, :, None] * gate, 1, 2)  # [B, n_out, n_in]
    z = nn.relu(
      nn.Dense(d)(jnp.concatenate([gated, jnp.broadcast_to(emb_out, (b, n_out, d))], axis=-1))
    )
    for _ in range(self.layers - 1):
      z = nn.relu(nn.Dense(d)(z))
    pred = Readout(d, t.n_reward)(z.reshape(b, -1))
    s_idx, d_idx = np.asarray(t.base_src, np.int32), np.asarray(t.base_dst, np.int32)
    return pred, {
      "penalty": jnp.mean(jnp.sum(gate, axis=(1, 2))),
      "strength": gate[:, s_idx, d_idx],
    }


def build_model(graph: CausalGraph, config: NCMConfig) -> nn.Module:
  """The flax module of `config.model` over `graph` (x [B, n_in] -> (returns [B, R], aux))."""
  topo = build_topology(graph, config.horizon)
  if config.model == "gnn":
    return GNN(
      topo,
      config.hidden,
      config.layers,
      config.state_conditioned,
      config.gate_hidden,
      config.edge_init,
    )
  if config.model == "attention":
    return Attention(topo, config.hidden, config.layers)
  return MLPScored(topo, config.hidden, config.layers, config.state_conditioned, config.gate_hidden)


# --- training ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Normalizer:
  """Training-set mean/std of the inputs [s, a] and of the returns."""

  x_mean: np.ndarray
  x_std: np.ndarray
  y_mean: np.ndarray
  y_std: np.ndarray

  @classmethod
  def fit(cls, data: Transitions) -> "Normalizer":
    x, y = data.inputs().astype(np.float64), data.returns.astype(np.float64)

    def std(a):
      s = a.std(axis=0)
      return np.where(s > 1e-6, s, 1.0).astype(np.float32)

    return cls(x.mean(0).astype(np.float32), std(x), y.mean(0).astype(np.float32), std(y))

  def x(self, data: Transitions) -> np.ndarray:
    return ((data.inputs() - self.x_mean) / self.x_std).astype(np.float32)

  def y(self, data: Transitions) -> np.ndarray:
    return ((data.returns - self.y_mean) / self.y_std).astype(np.float32)

  def to_dict(self) -> dict[str, list[float]]:
    return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(self).items()}

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "Normalizer":
    return cls(**{k: np.asarray(d[k], np.float32) for k in ("x_mean", "x_std", "y_mean", "y_std")})


def make_step_fn(model: nn.Module, config: NCMConfig) -> tuple[Callable, Callable]:
  """(init, step), the pieces of `make_train_fn` (pure; exposed so benchmarks can cost one step).

  init(key, x1, lr) -> (params, opt_state); step(params, opt_state, lambda_sparse, lr, xb, yb) ->
  (params, opt_state, loss, mse): one AdamW step on the minibatch (xb, yb).
  """

  if (
    config.train_dtype != "float32"
  ):  # mixed precision: float32 parameters, lower-precision activations
    model = model.clone(dtype=jnp.dtype(config.train_dtype))

  def loss_fn(params, lam, xb, yb):
    pred, aux = model.apply({"params": params}, xb)
    mse = jnp.mean((pred - yb) ** 2)
    return mse + lam * aux["penalty"], mse

  def optimizer(lr):
    return optax.adamw(lr, weight_decay=config.weight_decay)

  def init(key, x1, lr):
    params = model.init(key, x1)["params"]
    return params, optimizer(lr).init(params)

  def step(params, opt_state, lam, lr, xb, yb):
    (loss, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, lam, xb, yb)
    updates, opt_state = optimizer(lr).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, mse

  return init, step


def make_train_fn(model: nn.Module, config: NCMConfig, n_train: int) -> Callable:
  """A pure function (key, lambda_sparse, lr, x, y, x_val, y_val) -> (params, curve) training one member.

  `curve` = {"loss", "train_mse", "val_mse"}, one value per epoch. Wrap it in `jax.vmap` over the first
  three arguments for an ensemble and in `jax.jit` to compile it.
  """
  batch = min(config.batch_size, n_train)
  steps = n_train // batch
  init, train_step = make_step_fn(model, config)

  def train(key, lam, lr, x, y, x_val, y_val):
    k_init, k_epochs = jax.random.split(key)
    carry = init(k_init, x[:1], lr)

    def step(carry, idx):
      params, opt_state, loss, mse = train_step(*carry, lam, lr, x[idx], y[idx])
      return (params, opt_state), (loss, mse)

    def epoch(carry, k):
      perm = jax.random.permutation(k, n_train)[: steps * batch].reshape(steps, batch)
      carry, (loss, mse) = jax.lax.scan(step, carry, perm)
      val_pred, _ = model.apply({"params": carry[0]}, x_val)
      return carry, {
        "loss": loss.mean(),
        "train_mse": mse.mean(),
        "val_mse": jnp.mean((val_pred - y_val) ** 2),
      }

    (params, _), curve = jax.lax.scan(epoch, carry, jax.random.split(k_epochs, config.epochs))
    return params, curve

  return train


def member_keys(seed: int, n: int) -> jax.Array:
  """Key of ensemble member i: fold_in(PRNGKey(seed), i) (member i is the same for any ensemble size)."""
  base = jax.random.PRNGKey(seed)
  return jnp.stack([jax.random.fold_in(base, i) for i in range(n)])


def _normalizer_arrays(normalizer: Normalizer) -> tuple[jax.Array, ...]:
  return tuple(
    jnp.asarray(a)
    for a in (normalizer.x_mean, normalizer.x_std, normalizer.y_mean, normalizer.y_std)
  )


def _use_split(model: nn.Module, split: bool | None) -> bool:
  """Whether to call the GNN split: by default wherever it can (an ungated GNN); True is an error elsewhere."""
  can_split = isinstance(model, GNN) and not model.state_conditioned
  if split and not can_split:
    raise ValueError("split evaluation needs an ungated GNN")
  return can_split if split is None else bool(split)


def _make_batch_predict(
  model: nn.Module, normalizer: Normalizer, split: bool | None
) -> Callable[..., jax.Array]:
  """(member params, obs [N, O], action [N, A]) -> predicted returns [N, R], de-standardised (see `make_predict_fn`)."""
  x_mean, x_std, y_mean, y_std = _normalizer_arrays(normalizer)
  split = _use_split(model, split)
  n_state = model.topo.n_state if split else None

  def predict(params, obs, action):
    if split:
      xs = (obs - x_mean[:n_state]) / x_std[:n_state]
      xa = (action - x_mean[n_state:]) / x_std[n_state:]
      return y_mean + y_std * model.apply({"params": params}, xs, xa)[0]
    x = (jnp.concatenate([obs, action], -1) - x_mean) / x_std
    return y_mean + y_std * model.apply({"params": params}, x)[0]

  return predict


def make_predict_fn(
  model: nn.Module, normalizer: Normalizer, split: bool | None = None
) -> Callable[[Any, jax.Array, jax.Array], jax.Array]:
  """Pure (member params, obs [O], action [A]) -> predicted returns [R], de-standardised.

  An ungated GNN is called split (`GNN.__call__`): the same function, but its derivative w.r.t. the
  action, which every causal weight is, then skips the nodes that do not depend on the action.
  `split=False` forces the joint call (benchmarks compare the two); True is an error where it cannot apply.
  """
  batch_predict = _make_batch_predict(model, normalizer, split)

  def predict(params, obs, action):
    return batch_predict(params, obs[None], action[None])[0]

  return predict


def make_member_weights_fn(
  model: nn.Module, normalizer: Normalizer, n_state: int
) -> Callable[..., jax.Array]:
  """Pure (member params, obs, action or None) -> W [A, R] = d predicted return / d action.

  `action=None` evaluates at the behaviour policy's mean action (the training-set mean).
  """
  predict, a_mean = make_predict_fn(model, normalizer), jnp.asarray(normalizer.x_mean[n_state:])

  def weights(params, obs, action=None):
    action = a_mean if action is None else action
    return jax.jacfwd(lambda a: predict(params, obs, a))(action).T

  return weights


def make_weights_fn(
  model: nn.Module, normalizer: Normalizer, n_state: int
) -> Callable[..., jax.Array]:
  """Pure (params with a leading ensemble axis, obs, action or None) -> ensemble-mean W [A, R]."""
  member = make_member_weights_fn(model, normalizer, n_state)

  def weights(params, obs, action=None):
    return jnp.mean(jax.vmap(member, in_axes=(0, None, None))(params, obs, action), axis=0)

  return weights


def make_weight_vector_fn(
  model: nn.Module, normalizer: Normalizer, n_state: int, split: bool | None = None
) -> Callable[..., jax.Array]:
  """Pure (params [S, ...], obs, mix [R], action or None) -> ensemble-mean W @ mix [A], in one VJP.

  Equal to `weights_fn(params, obs, action) @ mix` by linearity of the derivative, but it costs one
  reverse pass per member instead of one forward-mode pass per action dimension: this is what the
  state-dependent correction evaluates at every rollout step. `split`: see `make_predict_fn`.
  """
  predict, a_mean = (
    make_predict_fn(model, normalizer, split),
    jnp.asarray(normalizer.x_mean[n_state:]),
  )

  def member(params, obs, mix, action):
    return jax.grad(lambda a: jnp.dot(predict(params, obs, a), mix))(action)

  def vector(params, obs, mix, action=None):
    action = a_mean if action is None else action
    return jnp.mean(
      jax.vmap(member, in_axes=(0, None, None, None))(params, obs, mix, action), axis=0
    )

  return vector


def make_batch_weight_vector_fn(
  model: nn.Module, normalizer: Normalizer, n_state: int, split: bool | None = None
) -> Callable[..., jax.Array]:
  """Pure (params [S, ...], obs [N, O], mix [R], action [N, A] or None) -> W(s_n) @ mix [N, A] for a batch.

  `make_weight_vector_fn` for N states at once: the model is applied to the whole batch (its native
  [node, batch, hidden] layout) and differentiated once, as the gradient of the batch's summed
  prediction (rows do not interact, so row n's gradient is state n's). Equal to vmapping the
  per-state function, without the per-state batch-1 arrays that the vmap has to rearrange.
  """
  predict, a_mean = (
    _make_batch_predict(model, normalizer, split),
    jnp.asarray(normalizer.x_mean[n_state:]),
  )

  def member(params, obs, mix, action):  # the batch's summed prediction . mix, differentiated once
    return jax.grad(lambda a: jnp.sum(predict(params, obs, a) @ mix))(action)

  def vector(params, obs, mix, action=None):
    action = jnp.broadcast_to(a_mean, (obs.shape[0], a_mean.shape[0])) if action is None else action
    return jnp.mean(
      jax.vmap(member, in_axes=(0, None, None, None))(params, obs, mix, action), axis=0
    )

  return vector


# --- the fitted model -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FittedNCM:
  """A trained NCM ensemble. `params` carry a leading ensemble axis (size `seeds`).

  Attributes:
    config, graph: what was fitted.
    params: flax params, every leaf [S, ...].
    normalizer: the standardisation of inputs and returns.
    curve: {"loss", "train_mse", "val_mse"} -> [S, epochs] per-epoch learning curves.
    precomputed_weights: [A, R] dataset-average W (see the module docstring's mapping rule).
    edge_weights: [n_inputs, n_outputs] mean edge strength (>= 0; 0 off the graph).
    meta: timings and sizes.
  """

  config: NCMConfig
  graph: CausalGraph
  params: Any
  normalizer: Normalizer
  curve: dict[str, np.ndarray]
  precomputed_weights: np.ndarray
  edge_weights: np.ndarray
  meta: dict[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def seeds(self) -> int:
    return int(jax.tree.leaves(self.params)[0].shape[0])

  @functools.cached_property
  def model(self) -> nn.Module:
    return build_model(self.graph, self.config)

  @functools.cached_property
  def predict_fn(self) -> Callable[[Any, jax.Array, jax.Array], jax.Array]:
    """Pure (member params, obs [O], action [A]) -> predicted returns [R] in return units."""
    return make_predict_fn(self.model, self.normalizer)

  @functools.cached_property
  def member_weights_fn(self) -> Callable[..., jax.Array]:
    """Pure (member params, obs [O], action [A] or None) -> W [A, R] of one ensemble member."""
    return make_member_weights_fn(self.model, self.normalizer, self.graph.n_state)

  @functools.cached_property
  def weights_fn(self) -> Callable[..., jax.Array]:
    """Pure, jittable (params [S, ...], obs [O], action [A] or None) -> ensemble-mean W [A, R]."""
    return make_weights_fn(self.model, self.normalizer, self.graph.n_state)

  @functools.cached_property
  def weight_vector_fn(self) -> Callable[..., jax.Array]:
    """Pure, jittable (params [S, ...], obs [O], mix [R], action or None) -> W @ mix [A] (one VJP)."""
    return make_weight_vector_fn(self.model, self.normalizer, self.graph.n_state)

  @property
  def batch_weight_vector_fn(self) -> Callable[..., jax.Array]:
    """(params, obs [N, O], mix) -> W(s_n) @ mix [N, A] in one call (`make_batch_weight_vector_fn`)."""
    return make_batch_weight_vector_fn(self.model, self.normalizer, self.graph.n_state)

  def weights(self, obs, action=None) -> np.ndarray:
    """W [A, R] at one state (numpy convenience around `weights_fn`)."""
    a = None if action is None else jnp.asarray(action, jnp.float32)
    return np.asarray(jax.jit(self.weights_fn)(self.params, jnp.asarray(obs, jnp.float32), a))

  def weights_dict(self) -> dict[str, Any]:
    """`precomputed_weights` keyed by action then reward name (for JSON)."""
    w = self.precomputed_weights
    return {
      a: {r: float(w[j, k]) for k, r in enumerate(self.graph.reward_names)}
      for j, a in enumerate(self.graph.action_names)
    }

  # --- files ---
  def save(self, directory: str | os.PathLike) -> Path:
    """Writes params.msgpack, ncm.json and graph.json into `directory` (each atomically)."""
    directory = Path(directory)
    storage.atomic_write_bytes(
      directory / "params.msgpack",
      flax.serialization.msgpack_serialize(jax.tree.map(np.asarray, self.params)),
    )
    self.graph.save(directory / "graph.json")
    storage.write_json(
      directory / "ncm.json",
      {
        "config": self.config.to_dict(),
        "normalizer": self.normalizer.to_dict(),
        "curve": {k: np.asarray(v).tolist() for k, v in self.curve.items()},
        "precomputed_weights": self.precomputed_weights.tolist(),
        "edge_weights": self.edge_weights.tolist(),
        "weights": self.weights_dict(),
        "meta": self.meta,
      },
    )
    return directory

  @classmethod
  def load(cls, directory: str | os.PathLike) -> "FittedNCM":
    directory = Path(directory)
    if not (directory / "ncm.json").exists():
      raise FileNotFoundError(f"no fitted NCM in {directory}")
    d = storage.read_json(directory / "ncm.json")
    params = flax.serialization.msgpack_restore((directory / "params.msgpack").read_bytes())
    return cls(
      config=NCMConfig.from_dict(d["config"]),
      graph=CausalGraph.load(directory / "graph.json"),
      params=jax.tree.map(jnp.asarray, params),
      normalizer=Normalizer.from_dict(d["normalizer"]),
      curve={k: np.asarray(v, np.float32) for k, v in d["curve"].items()},
      precomputed_weights=np.asarray(d["precomputed_weights"], np.float32),
      edge_weights=np.asarray(d["edge_weights"], np.float32),
      meta=d.get("meta", {}),
    )


def _check_compatible(data: Transitions, graph: CausalGraph) -> None:
  if (
    tuple(graph.input_names) != data.spec.input_names
    or tuple(graph.output_names) != data.spec.output_names
  ):
    raise ValueError(
      f"the causal graph's variables do not match the dataset's env {data.spec.name!r}"
    )


def _sample_rows(n: int, limit: int | None, seed: int) -> np.ndarray:
  if limit is None or n <= limit:
    return np.arange(n)
  return np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))


def _weights_chunk(
  graph: CausalGraph, config: "NCMConfig", members: int, budget_bytes: float = 2e9
) -> int:
  """Rows per call of the Jacobian W(s): forward mode over A actions keeps A tangents of every edge
  message and node state per row and member (a humanoid-sized graph needs ~0.3 GB a row at hidden 128)."""
  elements = (
    int(np.sum(graph.adjacency)) + len(graph.input_names) + len(graph.output_names)
  ) * config.horizon
  per_row = (
    4.0 * max(graph.n_action, 1) * max(members, 1) * elements * config.hidden * config.layers
  )
  return int(np.clip(budget_bytes // max(per_row, 1.0), 16, 4096))


def _summaries(
  model: nn.Module,
  params: Any,
  normalizer: Normalizer,
  graph: CausalGraph,
  data: Transitions,
  rows: np.ndarray,
  chunk: int = 4096,
) -> tuple[np.ndarray, np.ndarray]:
  """(precomputed W [A, R], edge strength [n_in, n_out]) averaged over `rows` and the ensemble."""
  wfn = jax.jit(jax.vmap(make_weights_fn(model, normalizer, graph.n_state), in_axes=(None, 0, 0)))
  strength_fn = jax.jit(
    jax.vmap(
      lambda p, x: jnp.mean(model.apply({"params": p}, x)[1]["strength"], axis=0), in_axes=(0, None)
    )
  )
  x = normalizer.x(data)
  w_sum, s_sum = 0.0, 0.0
  for start in range(0, len(rows), chunk):
    r = rows[start : start + chunk]
    w_sum = w_sum + np.asarray(
      wfn(params, jnp.asarray(data.obs[r]), jnp.asarray(data.action[r]))
    ).sum(0)
    s_sum = s_sum + np.asarray(strength_fn(params, jnp.asarray(x[r]))).mean(0) * len(r)
  edge = np.zeros(np.shape(graph.adjacency), np.float32)
  src, dst = np.nonzero(graph.adjacency)
  edge[src, dst] = s_sum / len(rows)
  return (w_sum / len(rows)).astype(np.float32), edge


def fit_ncm_sweep(
  data: Transitions,
  graph: CausalGraph,
  config: NCMConfig,
  seeds: int = 1,
  lambdas: Sequence[float] | None = None,
  lrs: Sequence[float] | None = None,
  progress_fn: Callable[[str, dict[str, Any]], None] | None = None,
) -> list[FittedNCM]:
  """Trains `seeds` members for each (lambda_sparse, lr) pair in ONE vmapped, jitted call.

  `lambdas` and `lrs` (default: the config's values) are zipped, broadcasting a single value; one
  `FittedNCM` per pair is returned, each with its `seeds` members.
  """
  _check_compatible(data, graph)
  if seeds < 1:
    raise ValueError("fit_ncm needs seeds >= 1")
  lambdas = list(lambdas) if lambdas is not None else [config.lambda_sparse]
  lrs = list(lrs) if lrs is not None else [config.lr]
  if len(lrs) == 1:
    lrs = lrs * len(lambdas)
  if len(lambdas) == 1:
    lambdas = lambdas * len(lrs)
  if len(lambdas) != len(lrs):
    raise ValueError(
      "fit_ncm_sweep: lambdas and lrs must have the same length (or one of them length 1)"
    )
  model = build_model(graph, config)  # validates the graph (action -> reward path)
  if config.val_fraction > 0 and len(np.unique(data.episode_id)) > 1:
    train, val = data.split(config.val_fraction, seed=config.seed)
  else:
    train, val = data, data.subset(np.arange(min(len(data), 1024)))
  normalizer = Normalizer.fit(train)
  vrows = _sample_rows(len(val), 4096, config.seed)
  x, y = jnp.asarray(normalizer.x(train)), jnp.asarray(normalizer.y(train))
  xv, yv = jnp.asarray(normalizer.x(val)[vrows]), jnp.asarray(normalizer.y(val)[vrows])
  n_pairs = len(lambdas)
  keys = jnp.tile(member_keys(config.seed, seeds), (n_pairs, 1))
  lam = jnp.repeat(jnp.asarray(lambdas, jnp.float32), seeds)
  lr = jnp.repeat(jnp.asarray(lrs, jnp.float32), seeds)
  train_fn = jax.jit(
    jax.vmap(make_train_fn(model, config, len(train)), in_axes=(0, 0, 0, None, None, None, None))
  )
  t0 = time.perf_counter()
  compiled = train_fn.lower(keys, lam, lr, x, y, xv, yv).compile()
  compile_s = time.perf_counter() - t0
  if progress_fn:
    progress_fn("compiled", {"compile_s": compile_s})
  t0 = time.perf_counter()
  params, curve = jax.block_until_ready(compiled(keys, lam, lr, x, y, xv, yv))
  train_s = time.perf_counter() - t0
  if not all(bool(jnp.all(jnp.isfinite(c))) for c in curve.values()):
    raise FloatingPointError(f"NCM ({config.model}) training diverged (non-finite loss); lower lr")
  if progress_fn:
    progress_fn(
      "trained", {"train_s": train_s, "final_val_mse": float(jnp.mean(curve["val_mse"][:, -1]))}
    )
  rows = _sample_rows(len(train), config.weight_samples, config.seed)
  out = []
  for p in range(n_pairs):
    members = jax.tree.map(lambda a: a[p * seeds : (p + 1) * seeds], params)
    cfg = dataclasses.replace(config, lambda_sparse=float(lambdas[p]), lr=float(lrs[p]))
    w, edge = _summaries(
      model, members, normalizer, graph, train, rows, chunk=_weights_chunk(graph, config, seeds)
    )
    meta = {
      "compile_s": compile_s,
      "train_s": train_s,
      "members_trained_together": seeds * n_pairs,
      "n_train": len(train),
      "n_val": len(val),
      "env": data.spec.name,
      "weight_rows": len(rows),
    }
    out.append(
      FittedNCM(
        cfg,
        graph,
        members,
        normalizer,
        {k: np.asarray(v[p * seeds : (p + 1) * seeds]) for k, v in curve.items()},
        w,
        edge,
        meta,
      )
    )
  return out


def fit_ncm(
  data: Transitions,
  graph: CausalGraph,
  config: NCMConfig = NCMConfig(),
  seeds: int = 1,
  progress_fn: Callable[[str, dict[str, Any]], None] | None = None,
) -> FittedNCM:
  """Fits an ensemble of `seeds` NCMs (vmapped, one jitted call) on `data` through `graph`."""
  return fit_ncm_sweep(data, graph, config, seeds=seeds, progress_fn=progress_fn)[0]
