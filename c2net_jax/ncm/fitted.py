"""`FittedNCM`: a trained NCM ensemble, its causal weights, and its file."""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax import artifact, identity
from c2net_jax.graph import CausalGraph
from c2net_jax.ncm.config import NCMConfig
from c2net_jax.ncm.models import build_model
from c2net_jax.ncm.normalizer import Normalizer
from c2net_jax.ncm.weights import (
  make_batch_weight_vector_fn,
  make_member_weights_fn,
  make_predict_fn,
  make_weight_vector_fn,
  make_weights_fn,
)

FILE = "ncm.npz"  # the artifact inside a fitted NCM's directory
KIND = "ncm"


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
    meta: timings and sizes; `env` and `spec_fingerprint`, the identity of the transitions it was
      fitted on (`c2net_jax.identity`; no fingerprint in NCMs that predate it).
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

  @property
  def identity(self) -> dict[str, str]:
    """{"env", "spec_fingerprint"} of the data it was fitted on ({} where none was recorded)."""
    return identity.record(self.meta)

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
    """Writes the ensemble to `directory`/ncm.npz (one artifact, written atomically).

    Arrays: the parameters (`params/...`), the normalizer, the learning curves, both weight
    summaries and the graph's matrices (`graph/...`); meta: the config, the graph's names, W by name
    (for reading), `meta` and, at the top level, the env's identity.
    """
    directory = Path(directory)
    graph_arrays, graph_meta = self.graph.to_artifact()
    tree = {
      "params": jax.tree.map(np.asarray, self.params),
      "normalizer": self.normalizer.to_dict(),
      "curve": self.curve,
      "precomputed_weights": self.precomputed_weights,
      "edge_weights": self.edge_weights,
      "graph": graph_arrays,
    }
    meta = {
      "config": self.config.to_dict(),
      "graph": graph_meta,
      "weights": self.weights_dict(),
      "meta": self.meta,
      **self.identity,
    }
    artifact.save(directory / FILE, tree, meta, kind=KIND, compress=True)
    return directory

  @classmethod
  def load(cls, directory: str | os.PathLike) -> "FittedNCM":
    """The NCM saved in `directory`: its ncm.npz, or the params.msgpack, ncm.json and graph.json
    of the earlier layout."""
    return artifact.read_dir(
      directory, FILE, cls._from_parts, "fitted NCM", KIND, ("ncm.json", _legacy_parts)
    )

  @classmethod
  def _from_parts(cls, tree: dict[str, Any], meta: dict[str, Any]) -> "FittedNCM":
    return cls(
      config=NCMConfig.from_dict(meta["config"]),
      graph=CausalGraph.from_artifact(tree["graph"], meta["graph"]),
      params=jax.tree.map(jnp.asarray, tree["params"]),
      normalizer=Normalizer.from_dict(tree["normalizer"]),
      curve={k: np.asarray(v, np.float32) for k, v in tree["curve"].items()},
      precomputed_weights=np.asarray(tree["precomputed_weights"], np.float32),
      edge_weights=np.asarray(tree["edge_weights"], np.float32),
      meta={**meta.get("meta", {}), **identity.record(meta)},
    )


def _legacy_parts(directory: Path, meta: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
  """(tree, meta) for `FittedNCM._from_parts` from the earlier layout (`meta`: its ncm.json)."""
  graph_arrays, graph_meta = artifact.load(directory / "graph.json")
  params = artifact.load_msgpack(directory / "params.msgpack")
  return {**meta, "params": params, "graph": graph_arrays}, {**meta, "graph": graph_meta}
