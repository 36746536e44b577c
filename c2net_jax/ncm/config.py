"""`NCMConfig`: which NCM to fit and how to train it."""

from __future__ import annotations

import dataclasses
from typing import Any

MODELS = ("gnn", "attention", "mlp")
TRAIN_DTYPES = (
  "float32",
  "bfloat16",
)  # NCMConfig.train_dtype: the GNN's activations while it trains


def _option(default: Any, doc: str, minimum: int | None = None) -> Any:
  """A field of `NCMConfig`: its default, what it sets (metadata "doc") and, for a count, its least
  valid value (metadata "minimum", which `__post_init__` checks)."""
  return dataclasses.field(default=default, metadata={"doc": doc, "minimum": minimum})


@dataclasses.dataclass(frozen=True)
class NCMConfig:
  """Options of the NCM and its training (the package docstring says how the models use them)."""

  model: str = _option("gnn", "gnn (C2-Net's GNN-NCM) or a one-step baseline: attention, mlp")
  hidden: int = _option(128, "width of every node embedding and hidden layer", 1)
  layers: int = _option(3, "GNN message-passing rounds (>= horizon); a baseline's MLP depth", 1)
  horizon: int = _option(1, "steps the GNN unrolls the graph over (baselines: 1)", 1)
  state_conditioned: bool = _option(False, "gate each edge by an MLP of its endpoints (gnn, mlp)")
  gate_hidden: int = _option(16, "hidden width of that gate (of the mlp baseline's scorer)", 1)
  edge_init: float = _option(0.1, "initial GNN edge weight w_e (small: L1 prunes unneeded edges)")
  lambda_sparse: float = _option(1e-3, "weight of the sparsity term in the loss")
  lr: float = _option(1e-3, "AdamW learning rate")
  weight_decay: float = _option(1e-4, "AdamW weight decay, on all parameters")
  epochs: int = _option(30, "passes over the training set", 1)
  batch_size: int = _option(256, "minibatch rows (an epoch's remainder is dropped)", 1)
  val_fraction: float = _option(0.1, "share of the episodes held out for the validation curve")
  weight_samples: int | None = _option(4096, "rows the W and edge summaries average (None: all)")
  seed: int = _option(0, "seeds initialisation, shuffling, the split and the averaged rows")
  train_dtype: str = _option("float32", "the GNN's activation dtype while it trains (TRAIN_DTYPES)")

  def __post_init__(self):
    if self.model not in MODELS:
      raise ValueError(f"NCM model must be one of {MODELS}, got {self.model!r}")
    for f in dataclasses.fields(self):
      if f.metadata["minimum"] is not None and getattr(self, f.name) < f.metadata["minimum"]:
        raise ValueError(f"NCMConfig.{f.name} must be >= {f.metadata['minimum']}")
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
