"""The causal weights as pure functions of the parameters: W[j, k](s, a) = d E[G_k | s, a] / d a_j.

Each factory takes the flax module and the `Normalizer` and returns a jittable function of the
member (or ensemble) parameters; `FittedNCM` holds ready-made ones.
"""

from __future__ import annotations

from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from c2net_jax.ncm.gnn import GNN
from c2net_jax.ncm.normalizer import Normalizer


def _use_split(model: nn.Module, split: bool | None) -> bool:
  """Whether to call the GNN split: by default wherever it can (an ungated GNN); True is an error elsewhere."""
  can_split = isinstance(model, GNN) and not model.state_conditioned
  if split and not can_split:
    raise ValueError("split evaluation needs an ungated GNN")
  return can_split if split is None else bool(split)


def _make_batch_predict(
  model: nn.Module, normalizer: Normalizer, split: bool | None = None
) -> Callable[..., jax.Array]:
  """Pure (member params, obs [N, O], action [N, A]) -> predicted returns [N, R], de-standardised (see `make_predict_fn`)."""
  x_mean, x_std, y_mean, y_std = normalizer.arrays()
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
