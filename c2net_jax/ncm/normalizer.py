"""`Normalizer`: the training set's mean and std of the NCM's inputs and returns."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.data import Transitions


@dataclasses.dataclass(frozen=True)
class Normalizer:
  """Training-set mean/std of the inputs [s, a] and of the returns (a std below 1e-6 counts as 1)."""

  x_mean: np.ndarray
  x_std: np.ndarray
  y_mean: np.ndarray
  y_std: np.ndarray

  @classmethod
  def fit(cls, data: Transitions) -> "Normalizer":
    x, y = data.inputs().astype(np.float64), data.returns.astype(np.float64)

    def std(a):
      s = a.std(axis=0)
      return np.where(s > 1e-6, s, 1.0).astype(np.float32)

    return cls(x.mean(0).astype(np.float32), std(x), y.mean(0).astype(np.float32), std(y))

  def x(self, data: Transitions) -> np.ndarray:
    return ((data.inputs() - self.x_mean) / self.x_std).astype(np.float32)

  def y(self, data: Transitions) -> np.ndarray:
    return ((data.returns - self.y_mean) / self.y_std).astype(np.float32)

  def arrays(self) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(x_mean, x_std, y_mean, y_std) as JAX arrays, for the jitted predictions."""
    return tuple(jnp.asarray(a) for a in (self.x_mean, self.x_std, self.y_mean, self.y_std))

  def to_dict(self) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "Normalizer":
    return cls(**{k: np.asarray(d[k], np.float32) for k in ("x_mean", "x_std", "y_mean", "y_std")})
