"""Message scheduling: which nodes each GNN round computes, and from which messages.

Only the nodes the readout depends on are computed. A node's embedding after round l is needed iff
it is read out (l = layers), or is needed after round l + 1 (its self term), or sends a message into
a node needed after round l + 1. These sets shrink with l, so with the nodes ordered by the last
round they are needed in (the read-out nodes first, in readout order) each round's nodes are a
prefix of the previous round's. Nodes in no set (an action without edges) are never computed; no
output depends on them.

The nodes are held in groups: one group, or for the split evaluation two, group 0 the nodes that
depend on the step-0 actions (`topology.action_dependent`) and group 1 the rest. A group-0 node may
hear a group-1 node, never the reverse, so group 1 is a function of the state alone.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from c2net_jax.ncm.topology import Topology, action_dependent

Part = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclasses.dataclass(frozen=True)
class Round:
  """The static indices of one message-passing round.

  The round updates the first `k_out[g]` of group g's nodes (in position order) and needs messages
  from the group-g nodes `senders[g]` (indices into the group's previous-round nodes, unique and
  sorted). `parts[(g_recv, g_send)]` = (edge, sender, receiver): the round sums unrolled edge
  `edges[edge[e]]` from message `sender[e]` of group g_send into node `receiver[e]` of group g_recv
  (sorted); pairs without edges are left out. `norm[g]`: 1/sqrt(in-degree) of the updated nodes,
  [k_out[g], 1, 1].
  """

  edges: np.ndarray
  k_out: tuple[int, ...]
  senders: tuple[np.ndarray, ...]
  parts: dict[tuple[int, int], Part]
  norm: tuple[np.ndarray, ...]


def _needed(topo: Topology, layers: int) -> list[set[int]]:
  """needed[l]: the nodes whose embedding after round l the readout depends on."""
  snd, rcv = np.asarray(topo.senders, np.int64), np.asarray(topo.receivers, np.int64)
  if len(rcv) and np.any(np.asarray(topo.node_input)[rcv] >= 0):
    raise AssertionError("an observed node receives messages")  # build_topology never does this
  needed = [set()] * layers + [set(topo.readout)]
  for layer in range(layers, 0, -1):
    needed[layer - 1] = needed[layer] | {int(s) for s, r in zip(snd, rcv) if r in needed[layer]}
  return needed


@functools.lru_cache(maxsize=128)
def schedule(
  topo: Topology, layers: int, split: bool = False
) -> tuple[tuple[np.ndarray, ...], tuple[Round, ...], np.ndarray]:
  """(ids, rounds, readout) of `layers` rounds over one group of nodes, or two with `split`.

  `ids[g]`: the node ids of group g in position order; `readout`: the index of each read-out node
  (in readout order) in the concatenation of the groups' nodes after the last round.
  """
  needed = _needed(topo, layers)
  last = {v: max(layer for layer in range(layers + 1) if v in needed[layer]) for v in needed[0]}
  order = list(topo.readout) + sorted(set(last) - set(topo.readout), key=lambda v: (-last[v], v))
  order = np.asarray(order, np.int64)
  pos = np.full(topo.n_nodes, -1, np.int64)
  pos[order] = np.arange(len(order))
  group = np.zeros(len(order), np.int64)  # per position
  if split:
    dep, inp = action_dependent(topo), np.asarray(topo.node_input)
    if np.any(dep & (inp >= 0) & (inp < topo.n_state)):
      raise AssertionError("an observed state node depends on the actions")  # they receive nothing
    group = np.where(dep[order], 0, 1)
  groups = range(int(group.max(initial=0)) + 1)
  rank = np.zeros(len(order), np.int64)  # a position's index within its group
  for g in groups:
    rank[group == g] = np.arange(int(np.sum(group == g)))
  snd, rcv = np.asarray(topo.senders, np.int64), np.asarray(topo.receivers, np.int64)
  in_norm = np.asarray(topo.in_norm, np.float32)
  rounds = []
  for layer in range(1, layers + 1):
    n_out = len(needed[layer])
    edges = np.nonzero((pos[rcv] >= 0) & (pos[rcv] < n_out))[0] if len(rcv) else np.zeros(0, int)
    edges = edges[np.argsort(pos[rcv[edges]], kind="stable")]  # sorted by receiver
    e_send, e_recv = pos[snd[edges]], pos[rcv[edges]]
    send_pos = np.unique(e_send)
    if np.any(group[e_recv] > group[e_send]):
      raise AssertionError("an action-independent node hears an action-dependent one")
    parts = {}
    for gr in groups:
      for gs in groups:
        e = np.nonzero((group[e_recv] == gr) & (group[e_send] == gs))[0]
        if len(e):
          parts[(gr, gs)] = (
            e.astype(np.int32),
            np.searchsorted(send_pos[group[send_pos] == gs], e_send[e]).astype(np.int32),
            rank[e_recv[e]].astype(np.int32),
          )
    out = [order[:n_out][group[:n_out] == g] for g in groups]
    rounds.append(
      Round(
        edges=edges.astype(np.int32),
        k_out=tuple(len(o) for o in out),
        senders=tuple(rank[send_pos[group[send_pos] == g]].astype(np.int32) for g in groups),
        parts=parts,
        norm=tuple(in_norm[o][:, None, None] for o in out),
      )
    )
  n_ro = len(needed[layers])
  offset = np.cumsum((0,) + rounds[-1].k_out)[group[:n_ro]]
  ids = tuple(order[group == g] for g in groups)
  return ids, tuple(rounds), (offset + rank[:n_ro]).astype(np.int32)
