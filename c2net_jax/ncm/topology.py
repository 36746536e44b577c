"""The discovered graph unrolled over the NCM's horizon: the nodes, edges and masks the models use."""

from __future__ import annotations

import dataclasses
import math

import jraph
import numpy as np

from c2net_jax.graph import CausalGraph


class NoActionRewardPath(ValueError):
  """The discovered graph gives the NCM no path from any action to any reward within its horizon:
  there is nothing to correct. A property of the data and the graph, not of the machine, so a
  pipeline that meets it stops for good (`run_dir.RunDir.stopped_json`)."""


@dataclasses.dataclass(frozen=True)
class Topology:
  """The static, H-step unrolled graph (tuples so that modules holding it stay hashable).

  Node kinds per step: states 0..H, actions and rewards 0..H-1, numbered states first, then actions,
  then rewards, each step by step.
  """

  n_state: int
  horizon: int
  base_src: tuple[int, ...]
  """Input j of each edge j -> i of the discovered graph (`np.nonzero(adjacency)` order)."""
  base_dst: tuple[int, ...]
  """Output i of each discovered edge."""
  senders: tuple[int, ...]
  """Sending node of each unrolled edge (the step-0 copies of all base edges first, then step 1...)."""
  receivers: tuple[int, ...]
  """Receiving node of each unrolled edge (output `next_x` at step h is state node x at step h+1)."""
  base_edge: tuple[int, ...]
  """The base edge each unrolled edge copies (all copies share its parameter)."""
  node_var: tuple[int, ...]
  """Variable of each node: a state, action or reward index in [s, a, r] order."""
  node_step: tuple[int, ...]
  """Step of each node."""
  node_input: tuple[int, ...]
  """Column of x = [s_t, a_t] observed at each node; -1 where the node is latent (steps > 0, rewards)."""
  readout: tuple[int, ...]
  """The nodes the readout scores: every reward node, then the step-H states."""
  in_norm: tuple[float, ...]
  """1 / sqrt(in-degree) of each node (1 without in-edges): its message sum's scale."""
  adjacency: tuple[tuple[bool, ...], ...]
  """The discovered adjacency [n_inputs, n_outputs] (the one-step baselines' candidate parents)."""

  @property
  def n_action(self) -> int:
    return len(self.adjacency) - self.n_state

  @property
  def n_reward(self) -> int:
    return len(self.adjacency[0]) - self.n_state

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
  steps = [(h, j, i) for h in range(horizon) for j, i in zip(base_src, base_dst)]
  senders = [index[("s", j, h)] if j < ns else index[("a", j - ns, h)] for h, j, _ in steps]
  receivers = [index[("s", i, h + 1)] if i < ns else index[("r", i - ns, h)] for h, _, i in steps]
  indeg = np.bincount(np.asarray(receivers, np.int64), minlength=len(nodes))
  topo = Topology(
    n_state=ns,
    horizon=horizon,
    node_var=tuple(var[k] + i for k, i, _ in nodes),
    base_src=base_src,
    base_dst=base_dst,
    senders=tuple(senders),
    receivers=tuple(receivers),
    base_edge=tuple(e for _ in range(horizon) for e in range(len(base_src))),
    node_step=tuple(h for _, _, h in nodes),
    node_input=tuple(
      (i if k == "s" else ns + i) if h == 0 and k in "sa" else -1 for k, i, h in nodes
    ),
    readout=tuple(index[("r", k, h)] for h in range(horizon) for k in range(nr))
    + tuple(index[("s", i, horizon)] for i in range(ns)),
    in_norm=tuple(float(1.0 / math.sqrt(max(d, 1))) for d in indeg),
    adjacency=tuple(tuple(bool(b) for b in row) for row in adj),
  )
  if not np.any(action_dependent(topo) & (np.asarray(topo.node_var) >= ns + na)):
    raise NoActionRewardPath(
      f"the causal graph has no path from any action to any reward within horizon {horizon} "
      f"(direct action->reward edges, or action->state->...->reward chains of at most {horizon} steps): "
      f"the NCM could not attribute any return to an action. Actions: {list(graph.action_names)}, "
      f"rewards: {list(graph.reward_names)}; check the discovered graph or raise the horizon."
    )
  return topo


def action_dependent(topo: Topology) -> np.ndarray:
  """Bool [n_nodes]: the step-0 action nodes and every node downstream of one in the unrolled graph.

  These are the nodes whose embeddings depend on a_t; every other node is a function of s_t alone.
  A reward among them is a return the NCM can attribute to an action.
  """
  dep = np.asarray(topo.node_input) >= topo.n_state
  children: dict[int, list[int]] = {}
  for s, r in zip(topo.senders, topo.receivers):
    children.setdefault(s, []).append(r)
  frontier = [int(v) for v in np.nonzero(dep)[0]]
  while frontier:
    frontier = [c for v in frontier for c in children.get(v, []) if not dep[c]]
    dep[frontier] = True
  return dep


def graphs_tuple(topo: Topology) -> jraph.GraphsTuple:
  """The unrolled graph as one `jraph.GraphsTuple` (numpy arrays), for jraph-style models and tools.

  `nodes` holds each node's `var`, `step`, `input` and `in_norm`, `edges` each edge's `base_edge` (the
  shared parameter it copies); `senders` / `receivers` are the topology's. One message-passing round
  of the GNN-NCM over it is `jraph.segment_sum(omega[base_edge] * Dense(h)[senders], receivers,
  n_nodes)` scaled by `in_norm`, which the tests check the optimised `GNN` against.
  """
  return jraph.GraphsTuple(
    nodes={
      "var": np.asarray(topo.node_var, np.int32),
      "step": np.asarray(topo.node_step, np.int32),
      "input": np.asarray(topo.node_input, np.int32),
      "in_norm": np.asarray(topo.in_norm, np.float32),
    },
    edges={"base_edge": np.asarray(topo.base_edge, np.int32)},
    senders=np.asarray(topo.senders, np.int32),
    receivers=np.asarray(topo.receivers, np.int32),
    n_node=np.asarray([topo.n_nodes], np.int32),
    n_edge=np.asarray([len(topo.senders)], np.int32),
    globals=None,
  )
