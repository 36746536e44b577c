"""Building blocks of the models: the readout, the rank-one Dense layer and the message sum."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

DENSE_FILL = 64
"""`GNN.aggregation` "auto" sums a part densely while its n_sum * n_send <= DENSE_FILL * its edges."""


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


class RankOneDense(nn.Dense):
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


def rows(a: jax.Array, idx: np.ndarray) -> jax.Array:
  """a[idx] along axis 0 for static indices; a slice where they are a contiguous range."""
  if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
    return a if len(idx) == a.shape[0] else a[int(idx[0]) : int(idx[0]) + len(idx)]
  return a[idx]


def dense_pays(receivers: np.ndarray, n_send: int, n_edges: int) -> bool:
  """`auto`'s rule: the summed adjacency (rows up to the last receiver, see `aggregate`) x senders is
  at most DENSE_FILL times the edge list."""
  return n_edges > 0 and (int(np.max(receivers)) + 1) * n_send <= DENSE_FILL * n_edges


def aggregate(
  omega: jax.Array,
  senders: np.ndarray,
  receivers: np.ndarray,
  msg: jax.Array,
  n: int,
  dense: bool,
) -> jax.Array:
  """[n, B, D]: sum over edges e of omega_e * msg[senders[e]] into row receivers[e] (sorted).

  `jax.ops.segment_sum` (which `jraph.segment_sum` aliases, called directly for its `mode`: the
  static indices are in bounds). `dense`: the same sum as one contraction with the weighted adjacency
  M[r, s] = sum of omega_e over the edges s -> r (a segment_sum of the E edge weights, a tiny array),
  so no per-edge [E, B, D] message is gathered, scaled and scattered (nor its gradient). It costs
  n_out * n_send * B * D multiply-adds against E * B * D and moves far fewer bytes: the better choice
  where bandwidth, not arithmetic, bounds the step (a GPU; `GNN.aggregation`).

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
    adj = jax.ops.segment_sum(omega, flat, n_sum * n_send).reshape(n_sum, n_send, -1)  # [r, s, 1|B]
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
      indices_are_sorted=True,
      mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS,
    )
  return agg if n_sum == n else jnp.pad(agg, ((0, n - n_sum),) + ((0, 0),) * (agg.ndim - 1))
