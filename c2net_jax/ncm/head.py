"""Amortised state-dependent weights: a small MLP s -> W(s) distilled from a fitted NCM.

Mode "state" of the correction needs W(s) @ m at every rollout step for every env. Computed exactly,
that is a reverse pass through the GNN-NCM per state, which on a large graph costs more than the
physics step it accompanies (`benchmarks/rollout_modes.py` measures both). A
`WeightHead` learns the map s -> W(s, a_mean) (the exact ensemble-mean weights at the behaviour
policy's mean action, which is what mode "state" evaluates) by regression on dataset states, after
the NCM is fitted; at decision time it costs one small MLP forward pass.

It is an approximation and says how good one it is: `fidelity` holds, on held-out states,
`r2_state` = 1 - MSE(head) / MSE(constant dataset-mean W), i.e. the share of the state-dependence of
W that the head captures (precomputed weights score 0), and `rel_error` = |W_head - W| / |W| over
all entries. The rollout uses it through the same interface as `FittedNCM` (`weight_vector_fn`,
`batch_weight_vector_fn`, `weights_fn`; pass `head.params` where the NCM's params would go).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from c2net_jax import artifact, identity
from c2net_jax.data import Transitions
from c2net_jax.ncm import FittedNCM

STATE_WEIGHTS = ("exact", "head")
FILE = "head.npz"  # the artifact inside a weight head's directory
KIND = "weight_head"
_SCALES = ("s_mean", "s_std", "w_mean", "w_std")  # WeightHead's arrays besides the parameters


@dataclasses.dataclass(frozen=True)
class HeadConfig:
  """Options of the distilled weight head and of its regression."""

  hidden: tuple[int, ...] = (256, 256)
  steps: int = 4000
  batch_size: int = 512
  lr: float = 1e-3
  states: int = (
    16384  # dataset states whose exact W(s) are computed as targets (train + validation)
  )
  val_fraction: float = 0.2
  chunk: int = 1024  # states per exact-weight call
  seed: int = 0

  def __post_init__(self):
    if not self.hidden or any(h < 1 for h in self.hidden):
      raise ValueError(f"HeadConfig.hidden needs positive layer widths, got {self.hidden}")
    for name in ("steps", "batch_size", "states", "chunk"):
      if getattr(self, name) < 1:
        raise ValueError(f"HeadConfig.{name} must be >= 1")
    if not 0.0 < self.val_fraction < 1.0:
      raise ValueError("HeadConfig.val_fraction must be in (0, 1)")
    if self.lr <= 0:
      raise ValueError("HeadConfig.lr must be > 0")

  def to_dict(self) -> dict[str, Any]:
    d = dataclasses.asdict(self)
    d["hidden"] = list(self.hidden)
    return d

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "HeadConfig":
    known = {f.name for f in dataclasses.fields(cls)}
    d = {k: v for k, v in d.items() if k in known}
    if "hidden" in d:
      d["hidden"] = tuple(int(h) for h in d["hidden"])
    return cls(**d)


class MLP(nn.Module):
  """ReLU MLP from the standardised state to the standardised, flattened W [A * R].

  The output layer starts at 0, so an untrained head gives the dataset-mean W (`r2_state` 0) and
  training starts from the precomputed weights rather than from noise.
  """

  hidden: Sequence[int]
  out: int

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    for width in self.hidden:
      x = nn.relu(nn.Dense(width)(x))
    return nn.Dense(self.out, kernel_init=nn.initializers.zeros)(x)


@dataclasses.dataclass(frozen=True)
class WeightHead:
  """A distilled s -> W(s) [A, R]. Arrays: the state standardisation and the per-entry scale of W."""

  config: HeadConfig
  params: Any
  s_mean: np.ndarray
  s_std: np.ndarray
  w_mean: np.ndarray  # [A, R]
  w_std: np.ndarray  # [A, R]
  fidelity: dict[str, float] = dataclasses.field(default_factory=dict)
  meta: dict[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def identity(self) -> dict[str, str]:
    """{"env", "spec_fingerprint"} of its NCM's data (`meta`; {} where none was recorded)."""
    return identity.record(self.meta)

  @property
  def n_action(self) -> int:
    return int(self.w_mean.shape[0])

  @property
  def n_reward(self) -> int:
    return int(self.w_mean.shape[1])

  @property
  def model(self) -> MLP:
    return MLP(tuple(self.config.hidden), self.n_action * self.n_reward)

  def _batch_weights(self) -> Callable[[Any, jax.Array], jax.Array]:
    model, shape = self.model, (self.n_action, self.n_reward)
    s_mean, s_std = jnp.asarray(self.s_mean), jnp.asarray(self.s_std)
    w_mean, w_std = jnp.asarray(self.w_mean), jnp.asarray(self.w_std)

    def weights(params, obs):  # obs [N, O] -> W [N, A, R]
      out = model.apply({"params": params}, (obs - s_mean) / s_std)
      return w_mean + w_std * out.reshape(obs.shape[:-1] + shape)

    return weights

  @property
  def weights_fn(self) -> Callable[..., jax.Array]:
    """Pure (params, obs [O], action=None) -> W [A, R]. The head knows W only at the mean action."""
    batch = self._batch_weights()

    def weights(params, obs, action=None):
      _no_action(action)
      return batch(params, obs[None])[0]

    return weights

  @property
  def weight_vector_fn(self) -> Callable[..., jax.Array]:
    """Pure (params, obs [O], mix [R], action=None) -> W(s) @ mix [A]."""
    weights = self.weights_fn
    return lambda params, obs, mix, action=None: weights(params, obs, action) @ mix

  @property
  def batch_weight_vector_fn(self) -> Callable[..., jax.Array]:
    """Pure (params, obs [N, O], mix [R], action=None) -> W(s_n) @ mix [N, A]."""
    batch = self._batch_weights()

    def vector(params, obs, mix, action=None):
      _no_action(action)
      return batch(params, obs) @ mix

    return vector

  # --- files ---
  def save(self, directory: str | os.PathLike) -> Path:
    """Writes the head to `directory`/head.npz (one artifact, written atomically): the parameters
    (`params/...`) and the four scale arrays, with the config, `fidelity`, `meta` and, at the top
    level, the env's identity as its meta."""
    directory = Path(directory)
    tree = {"params": jax.tree.map(np.asarray, self.params)}
    tree.update({k: getattr(self, k) for k in _SCALES})
    meta = {"config": self.config.to_dict(), "fidelity": self.fidelity, "meta": self.meta}
    meta.update(self.identity)
    artifact.save(directory / FILE, tree, meta, kind=KIND, compress=True)
    return directory

  @classmethod
  def load(cls, directory: str | os.PathLike) -> "WeightHead":
    """The head saved in `directory`: its head.npz, or the head.msgpack and head.json of the
    earlier layout."""
    return artifact.read_dir(
      directory, FILE, _from_parts, "weight head", KIND, ("head.json", _legacy_parts)
    )


def _from_parts(tree: dict[str, Any], meta: dict[str, Any]) -> WeightHead:
  """The head of `WeightHead.save`'s arrays (nested) and meta."""
  scales = {k: np.asarray(tree[k], np.float32) for k in _SCALES}
  params = jax.tree.map(jnp.asarray, tree["params"])
  config = HeadConfig.from_dict(meta["config"])
  fidelity = meta.get("fidelity", {})
  provenance = {**meta.get("meta", {}), **identity.record(meta)}
  return WeightHead(config, params, **scales, fidelity=fidelity, meta=provenance)


def _legacy_parts(directory: Path, meta: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
  """(tree, meta) for `_from_parts` from the earlier layout (`meta`: its head.json)."""
  return {**meta, "params": artifact.load_msgpack(directory / "head.msgpack")}, meta


def check_state_weights(state_weights: str, mode: str) -> None:
  """`state_weights` names where mode state takes W(s) from: "exact" (the NCM) or "head" (distilled)."""
  if state_weights not in STATE_WEIGHTS:
    raise ValueError(
      f"unknown state_weights {state_weights!r}; choose one of: {', '.join(STATE_WEIGHTS)}"
    )
  if state_weights == "head" and mode != "state":
    raise ValueError(f"state_weights='head' applies to mode 'state' only (mode is {mode!r})")


def _no_action(action) -> None:
  if action is not None:
    raise ValueError(
      "a WeightHead gives W(s) at the behaviour policy's mean action only; use the NCM for W(s, a)"
    )


def exact_state_weights(fitted: FittedNCM, obs: np.ndarray, chunk: int = 1024) -> np.ndarray:
  """The NCM's ensemble-mean W(s_n, a_mean) [N, A, R]: one batched VJP per reward component and chunk."""
  vector = jax.jit(fitted.batch_weight_vector_fn)
  n_reward = len(fitted.graph.reward_names)
  eye = jnp.eye(n_reward, dtype=jnp.float32)
  out = []
  for start in range(0, len(obs), chunk):
    o = jnp.asarray(obs[start : start + chunk], jnp.float32)
    out.append(
      np.stack([np.asarray(vector(fitted.params, o, eye[k])) for k in range(n_reward)], -1)
    )
  return np.concatenate(out, 0)


def fidelity(predicted: np.ndarray, exact: np.ndarray, mean_w: np.ndarray) -> dict[str, float]:
  """`r2_state` (share of W's state-dependence captured; a constant `mean_w` scores 0) and `rel_error`."""
  sse = float(np.sum((predicted - exact) ** 2))
  sst = float(np.sum((exact - mean_w) ** 2))
  return {
    "r2_state": 1.0 - sse / sst if sst > 0 else float("nan"),
    "rel_error": float(np.sqrt(sse / max(float(np.sum(exact**2)), 1e-30))),
    "state_variation": float(np.sqrt(sst / max(float(np.sum(exact**2)), 1e-30))),
  }


def _make_fit_fn(model: MLP, config: HeadConfig) -> Callable:
  optimizer = optax.adam(optax.cosine_decay_schedule(config.lr, config.steps))

  def fit(key, x, y):
    params = model.init(key, x[:1])["params"]

    def step(carry, k):
      params, opt_state = carry
      rows = jax.random.randint(k, (config.batch_size,), 0, x.shape[0])
      loss, grad = jax.value_and_grad(
        lambda p: jnp.mean((model.apply({"params": p}, x[rows]) - y[rows]) ** 2)
      )(params)
      updates, opt_state = optimizer.update(grad, opt_state, params)
      return (optax.apply_updates(params, updates), opt_state), loss

    (params, _), losses = jax.lax.scan(
      step, (params, optimizer.init(params)), jax.random.split(key, config.steps)
    )
    return params, losses

  return fit


def distill_weight_head(
  fitted: FittedNCM,
  data: Transitions,
  config: HeadConfig = HeadConfig(),
  progress_fn: Callable[[str, dict[str, Any]], None] | None = None,
) -> WeightHead:
  """Fits a `WeightHead` to the NCM's exact W(s) on up to `config.states` of `data`'s states.

  Validation states come from other episodes than the training states where `data` has several.
  `data` must be of the NCM's env (`identity.check`); the head records that env.
  """
  identity.check("the dataset", data.identity, "the NCM", fitted.identity)
  if len(data) < 2:
    raise ValueError("distilling a weight head needs at least 2 transitions")
  n_state, n_action, n_reward = (
    fitted.graph.n_state,
    len(fitted.graph.action_names),
    len(fitted.graph.reward_names),
  )
  if data.obs.shape[1] != n_state:
    raise ValueError(
      f"the dataset's states have {data.obs.shape[1]} dimensions, the NCM's graph {n_state}"
    )
  rng = np.random.default_rng(config.seed)
  if len(np.unique(data.episode_id)) > 1:
    train, val = data.split(config.val_fraction, seed=config.seed)
  else:
    idx = rng.permutation(len(data))
    cut = max(1, int(round(config.val_fraction * len(data))))
    train, val = data.subset(np.sort(idx[cut:])), data.subset(np.sort(idx[:cut]))
  n_val = min(len(val), max(1, int(round(config.states * config.val_fraction))))
  n_train = min(len(train), config.states - n_val)
  s_train = train.obs[np.sort(rng.choice(len(train), n_train, replace=False))]
  s_val = val.obs[np.sort(rng.choice(len(val), n_val, replace=False))]

  t0 = time.perf_counter()  # one pass (one compiled function) over training and validation states
  w_train, w_val = np.split(
    exact_state_weights(fitted, np.concatenate([s_train, s_val]), config.chunk), [len(s_train)]
  )
  targets_s = time.perf_counter() - t0
  if progress_fn:
    progress_fn("targets", {"states": len(s_train) + len(s_val), "seconds": targets_s})
  if not (np.all(np.isfinite(w_train)) and np.all(np.isfinite(w_val))):
    raise FloatingPointError("the NCM's state weights are not finite; refit the NCM")

  s_mean = s_train.mean(0).astype(np.float32)
  s_std = np.where(s_train.std(0) > 1e-6, s_train.std(0), 1.0).astype(np.float32)
  w_mean = w_train.mean(0).astype(np.float32)
  w_std = np.where(
    w_train.std(0) > 1e-12, w_train.std(0), max(float(np.abs(w_train).max()), 1e-12)
  ).astype(np.float32)
  model = MLP(tuple(config.hidden), n_action * n_reward)
  x = jnp.asarray((s_train - s_mean) / s_std, jnp.float32)
  y = jnp.asarray(((w_train - w_mean) / w_std).reshape(len(s_train), -1), jnp.float32)
  t0 = time.perf_counter()
  params, losses = jax.block_until_ready(
    jax.jit(_make_fit_fn(model, config))(jax.random.PRNGKey(config.seed), x, y)
  )
  fit_s = time.perf_counter() - t0
  if not bool(jnp.all(jnp.isfinite(losses))):
    raise FloatingPointError(
      "weight-head regression diverged (non-finite loss); lower HeadConfig.lr"
    )
  head = WeightHead(config, params, s_mean, s_std, w_mean, w_std)
  batch = jax.jit(head._batch_weights())
  fid = fidelity(np.asarray(batch(params, jnp.asarray(s_val, jnp.float32))), w_val, w_mean)
  fid_train = fidelity(
    np.asarray(batch(params, jnp.asarray(s_train, jnp.float32))), w_train, w_mean
  )
  fid.update({f"train_{k}": v for k, v in fid_train.items()})
  meta = {
    "n_train_states": len(s_train),
    "n_val_states": len(s_val),
    "targets_s": targets_s,
    "fit_s": fit_s,
    "final_loss": float(np.mean(np.asarray(losses)[-100:])),
    "env": data.spec.name,
    "ncm_members": fitted.seeds,
    "action_names": list(fitted.graph.action_names),
    "reward_names": list(fitted.graph.reward_names),
    **(fitted.identity or data.identity),
  }
  if progress_fn:
    progress_fn("fitted", {**fid, "fit_s": fit_s})
  return dataclasses.replace(head, fidelity=fid, meta=meta)
