"""Stage `fit`: train an NCM ensemble on transitions through a causal graph, and summarise its W."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax import identity
from c2net_jax.data import Transitions
from c2net_jax.graph import CausalGraph
from c2net_jax.ncm.config import NCMConfig
from c2net_jax.ncm.fitted import FittedNCM
from c2net_jax.ncm.models import build_model
from c2net_jax.ncm.normalizer import Normalizer
from c2net_jax.ncm.training import make_train_fn, member_keys
from c2net_jax.ncm.weights import make_weights_fn


def check_compatible(data: Transitions, graph: CausalGraph) -> None:
  """A ValueError unless `graph` is over `data`'s env: the same input and output names, in order
  (the NCM reads the dataset's columns by the graph's positions), and the same env fingerprint
  where both record one (`c2net_jax.identity`)."""
  if (
    tuple(graph.input_names) != data.spec.input_names
    or tuple(graph.output_names) != data.spec.output_names
  ):
    raise ValueError(
      f"the causal graph's variables do not match the dataset's env {data.spec.name!r}"
    )
  identity.check("the causal graph", graph.identity, "the dataset", data.identity)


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
  check_compatible(data, graph)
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
      **data.identity,  # the NCM belongs to the env of its data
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
