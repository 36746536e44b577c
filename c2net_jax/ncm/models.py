"""The one-step baselines (attention, MLP-scored) and `build_model`, which picks a model by name."""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.graph import CausalGraph
from c2net_jax.ncm.config import NCMConfig
from c2net_jax.ncm.gnn import GNN
from c2net_jax.ncm.layers import Readout
from c2net_jax.ncm.topology import Topology, build_topology


def _input_embedding(module: nn.Module, x: jax.Array, n_in: int, d: int) -> jax.Array:
  proj = module.param("value_proj", nn.initializers.normal(1.0), (n_in, d))
  emb = module.param("input_embed", nn.initializers.normal(1.0), (n_in, d))
  return x[..., None] * proj + emb  # [B, n_in, D]


def _returns(h: jax.Array, emb_out: jax.Array, layers: int, n_reward: int) -> jax.Array:
  """Each output's embedding, an MLP of its features h [B, n_out, F] and its own embedding; then the
  readout of them all. Called inside a model's compact method, whose Dense layers these become."""
  b, (n_out, d) = h.shape[0], emb_out.shape
  z = nn.relu(nn.Dense(d)(jnp.concatenate([h, jnp.broadcast_to(emb_out, (b, n_out, d))], axis=-1)))
  for _ in range(layers - 1):
    z = nn.relu(nn.Dense(d)(z))
  return Readout(d, n_reward)(z.reshape(b, -1))


class OneStepModel(nn.Module):
  """What both baselines hold: the (one-step) topology, the hidden width and the per-output MLP depth."""

  topo: Topology
  hidden: int
  layers: int


class Attention(OneStepModel):
  """Action-queried attention world model: attention weights over candidate parents = causal weights."""

  @nn.compact
  def __call__(self, x: jax.Array):
    t, d = self.topo, self.hidden
    mask = np.asarray(t.adjacency, bool).T  # [n_out, n_in]
    h_in = _input_embedding(self, x, mask.shape[1], d)
    emb_out = self.param("output_embed", nn.initializers.normal(1.0), (mask.shape[0], d))
    a_enc = nn.Dense(d, name="action_encoder")(x[:, t.n_state :])
    q = nn.Dense(d, name="query")(emb_out[None] + a_enc[:, None])
    k, v = nn.Dense(d, name="key")(h_in), nn.Dense(d, name="value")(h_in)
    logits = jnp.where(mask, jnp.einsum("bod,bid->boi", q, k) / math.sqrt(d), -1e9)
    alpha = jax.nn.softmax(logits, axis=-1) * mask  # outputs without parents get all-zero weights
    pred = _returns(jnp.einsum("boi,bid->bod", alpha, v), emb_out, self.layers, t.n_reward)
    entropy = -jnp.sum(alpha * jnp.log(alpha + 1e-12), axis=-1)
    src, dst = np.asarray(t.base_src, np.int32), np.asarray(t.base_dst, np.int32)
    return pred, {"penalty": jnp.mean(entropy), "strength": alpha[:, dst, src]}


class MLPScored(OneStepModel):
  """MLP-scored world model: an MLP gates every candidate edge; outputs are MLPs of gated parents."""

  state_conditioned: bool
  gate_hidden: int

  @nn.compact
  def __call__(self, x: jax.Array):
    t, d, b = self.topo, self.hidden, x.shape[0]
    mask = np.asarray(t.adjacency, bool)  # [n_in, n_out]
    n_in, n_out = mask.shape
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
    pred = _returns(gated, emb_out, self.layers, t.n_reward)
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
