"""`GNN`: C2-Net's GNN-NCM over the unrolled graph (see the package docstring for the model)."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.ncm.layers import RankOneDense, Readout, aggregate, dense_pays, rows
from c2net_jax.ncm.schedule import Round, schedule
from c2net_jax.ncm.topology import Topology


def _values(x: jax.Array, column: np.ndarray) -> jax.Array:
  """[n, B]: the observed value of each node, x[:, column] (0 where column < 0: a latent node)."""
  return jnp.where((column >= 0)[:, None], x.T[np.maximum(column, 0)], 0.0)


class GNN(nn.Module):
  """GNN-NCM over the unrolled graph; node arrays are laid out [node, batch, hidden].

  Computed as the package docstring's message passing, restricted to what the readout depends on (see
  `schedule`): each round updates only the nodes that a later round or the readout reads and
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
  # How each round sums its messages (`aggregate`): "segment" (gather, scale, segment_sum per
  # edge), "dense" (one contraction with the round's weighted adjacency), or "auto": dense off-CPU
  # (GPU/TPU steps are bound by memory traffic, and the contraction moves far fewer bytes) for rounds
  # whose adjacency is not much larger than their edge list (n_sum * n_send <= DENSE_FILL * E) and
  # when the edge weights are not state-gated (a gated adjacency has a batch axis); segment on CPUs,
  # where arithmetic bounds the step. The same function either way (up to float summation order) and
  # the same parameters.
  aggregation: str = "auto"
  # Computation dtype of the node arrays, messages and readout (None: float32). Parameters stay float32.
  # bfloat16 halves the bytes that bound a GPU training step (`NCMConfig.train_dtype`, training only).
  dtype: Any = None

  def _add_messages(self, h: jax.Array, r: Round, g: int, om: jax.Array, msgs, auto_dense: bool):
    """h + the normalised sum of round `r`'s messages into group g (`msgs[gs]`: group gs's)."""
    agg = None
    for gs in range(len(msgs)):
      if (g, gs) not in r.parts:
        continue
      e, senders, receivers = r.parts[(g, gs)]
      dense = self.aggregation == "dense" or (
        auto_dense and dense_pays(receivers, len(r.senders[gs]), len(e))
      )
      part = aggregate(rows(om, e), senders, receivers, msgs[gs], r.k_out[g], dense)
      agg = part if agg is None else agg + part
    return h if agg is None else h + agg * jnp.asarray(r.norm[g], h.dtype)

  @nn.compact
  def __call__(self, x: jax.Array, x_action: jax.Array | None = None):
    """x [B, n_in] (standardised [s, a]) -> (returns [B, R], aux); or, split, x [B, n_state] and x_action [B, n_action].

    The split call is the same function of the same parameters, evaluated with the nodes that depend
    on the actions (the step-0 action nodes and their descendants) held apart from those that do not
    (`schedule(split=True)`). Differentiated w.r.t. the actions only, as the causal weights are, JAX
    then carries tangents for the action-dependent nodes alone: the state-only nodes and their
    messages are computed once, without the backward pass that the joint [node, batch, hidden]
    arrays would force on every node. Ungated edges only (a gate reads its sender's value, an
    action's included).
    """
    t, d = self.topo, self.hidden
    if self.aggregation not in ("auto", "segment", "dense"):
      raise ValueError(
        f"aggregation must be 'auto', 'segment' or 'dense', not {self.aggregation!r}"
      )
    split = x_action is not None
    if split and self.state_conditioned:
      raise ValueError(
        "GNN: the split (state, action) call needs ungated edges (state_conditioned=False)"
      )
    auto_dense = (
      self.aggregation == "auto" and jax.default_backend() != "cpu" and not self.state_conditioned
    )
    b = x.shape[0]
    var, step, inp = (np.asarray(a) for a in (t.node_var, t.node_step, t.node_input))
    proj = self.param("value_proj", nn.initializers.normal(1.0), (t.n_vars, d))
    emb = self.param("var_embed", nn.initializers.normal(1.0), (t.n_vars, d))
    step_emb = self.param("step_embed", nn.initializers.normal(0.1), (t.horizon + 1, d))
    w = self.param("edge_weight", nn.initializers.constant(self.edge_init), (t.n_base,))
    # Initial embeddings h_v = vals_v * p_v + c_v (vals is 0 at unobserved nodes), kept factored.
    p, c = proj[var], emb[var] + step_emb[step]
    omega = w[np.asarray(t.base_edge, np.int32)][:, None]  # [E, 1], or [E, B] when gated
    ids, rounds, readout = schedule(t, self.layers, split)
    vals = None if split else _values(x, inp)  # [N, B]

    def factors(g: int, nodes: np.ndarray):
      """(p, c, value) of the nodes (ids) of group g: their initial embeddings, kept factored."""
      if not split:
        v = vals[nodes]
      elif g == 0:  # the action-dependent group: its observed nodes are actions
        v = _values(x_action, inp[nodes] - t.n_state)
      else:
        v = _values(x, inp[nodes])
      return p[nodes], c[nodes], v

    snd, rcv = np.asarray(t.senders, np.int32), np.asarray(t.receivers, np.int32)
    if self.state_conditioned and len(snd):
      # [h_src, h_dst] is rank one too: receivers are never observed, so h_dst = c_dst.
      pair = RankOneDense(self.gate_hidden, name="gate_hidden")(
        jnp.concatenate([p[snd], jnp.zeros((len(rcv), d))], axis=-1),
        jnp.concatenate([c[snd], c[rcv]], axis=-1),
        vals[snd],
      )
      gate = nn.Dense(1, kernel_init=nn.initializers.zeros, name="gate_out")(nn.relu(pair))
      omega = omega * 2.0 * nn.sigmoid(gate[..., 0])
    groups = range(len(ids))
    hs = None  # per group, the previous round's node embeddings [n_g, B, D] (in position order)
    for layer, r in enumerate(rounds):
      if layer == 0:  # h_v is rank one over the batch
        upd = RankOneDense(d, dtype=self.dtype, name="update_0")
        mes = RankOneDense(d, dtype=self.dtype, name="message_0")
        self_terms = [upd(*factors(g, ids[g][: r.k_out[g]])) for g in groups]
        msgs = [mes(*factors(g, ids[g][r.senders[g]])) for g in groups]
      else:
        upd = nn.Dense(d, dtype=self.dtype, name=f"update_{layer}")
        mes = nn.Dense(d, dtype=self.dtype, name=f"message_{layer}")
        self_terms = [upd(hs[g][: r.k_out[g]]) for g in groups]
        msgs = [mes(rows(hs[g], r.senders[g])) for g in groups]
      om = omega[r.edges]
      hs = [nn.relu(self._add_messages(self_terms[g], r, g, om, msgs, auto_dense)) for g in groups]
    nodes = rows(jnp.concatenate(hs, axis=0), readout)  # the read-out nodes, in readout order
    z = jnp.transpose(nodes, (1, 0, 2)).reshape(b, -1)
    pred = Readout(d, t.n_reward, self.dtype)(z)
    strength = jnp.broadcast_to(jnp.abs(omega[: t.n_base]).T, (b, t.n_base))
    return pred, {"penalty": jnp.sum(jnp.abs(w)), "strength": strength}
