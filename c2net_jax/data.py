"""The transition dataset: (s_t, a_t) -> (s_t+1, reward components), plus Monte Carlo returns.

One `Transitions` object is what `collect` writes and what `discover` and `ncm` read. The causal
model's inputs are `inputs()` = [s_t, a_t] and its outputs `outputs()` = [s_t+1, r_t components], in
the order of `spec.input_names` / `spec.output_names`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from c2net_jax import artifact, identity
from envs.spec import EnvSpec

KIND = "transitions"
_META = ("spec", "meta", "spec_fingerprint")  # the fields that are not arrays
_FROM_SPEC = ""  # `spec_fingerprint`'s default: the fingerprint of `spec`


@dataclasses.dataclass(frozen=True)
class Transitions:
  """A flat set of N transitions.

  Attributes:
    obs, action, next_obs: [N, obs_size], [N, action_size], [N, obs_size].
    rewards: [N, num_rewards] reward components of each step (their sum is the env reward).
    done: [N] 1.0 where the step terminated the episode (a fall), else 0.0.
    episode_id: [N] int, a distinct id per (env, episode) so boundaries can be recovered.
    returns: [N, num_rewards] discounted Monte Carlo return of each component from this step to the
      end of its episode (episodes cut by the end of collection are not bootstrapped).
    spec: the env spec.
    meta: provenance (policy, noise, gamma, seed, ...).
    spec_fingerprint: `spec.fingerprint()` of the env the data came from (computed when not
      given); None for transitions read from a file that predates recorded fingerprints, whose
      env the loaders then check by its variable names only (`c2net_jax.identity`).
  """

  obs: np.ndarray
  action: np.ndarray
  next_obs: np.ndarray
  rewards: np.ndarray
  done: np.ndarray
  episode_id: np.ndarray
  returns: np.ndarray
  spec: EnvSpec
  meta: dict[str, Any] = dataclasses.field(default_factory=dict)
  spec_fingerprint: str | None = _FROM_SPEC

  def __post_init__(self):
    if self.spec_fingerprint == _FROM_SPEC:
      object.__setattr__(self, "spec_fingerprint", self.spec.fingerprint())
    n = self.obs.shape[0]
    for name in ("action", "next_obs", "rewards", "done", "episode_id", "returns"):
      if getattr(self, name).shape[0] != n:
        raise ValueError(
          f"Transitions: {name} has {getattr(self, name).shape[0]} rows, obs has {n}"
        )
    if self.obs.shape[1] != self.spec.obs_size or self.action.shape[1] != self.spec.action_size:
      raise ValueError("Transitions: array widths do not match the env spec")
    if self.rewards.shape[1] != self.spec.num_rewards:
      raise ValueError("Transitions: reward components do not match the env spec")

  def __len__(self) -> int:
    return int(self.obs.shape[0])

  @property
  def identity(self) -> dict[str, str]:
    """{"env", "spec_fingerprint"} of the env the data came from ({} where none was recorded)."""
    return identity.record(
      {identity.ENV: self.spec.name, identity.FINGERPRINT: self.spec_fingerprint}
    )

  def inputs(self) -> np.ndarray:
    """[N, obs_size + action_size]: s_t then a_t."""
    return np.concatenate([self.obs, self.action], axis=1)

  def outputs(self) -> np.ndarray:
    """[N, obs_size + num_rewards]: s_t+1 then the reward components r_t."""
    return np.concatenate([self.next_obs, self.rewards], axis=1)

  def subset(self, index: np.ndarray) -> "Transitions":
    arrays = {name: a[index] for name, a in self._arrays().items()}
    return Transitions(
      spec=self.spec, meta=dict(self.meta), spec_fingerprint=self.spec_fingerprint, **arrays
    )

  def split(self, holdout_fraction: float, seed: int = 0) -> tuple["Transitions", "Transitions"]:
    """Splits by episode (not by row) so held-out data shares no episode with training data."""
    episodes = np.unique(self.episode_id)
    rng = np.random.default_rng(seed)
    rng.shuffle(episodes)
    n_hold = max(1, int(round(holdout_fraction * len(episodes))))
    hold = np.isin(self.episode_id, episodes[:n_hold])
    if hold.all() or not hold.any():  # one long episode: split by time instead
      cut = int(len(self) * (1 - holdout_fraction))
      hold = np.arange(len(self)) >= cut
    return self.subset(~hold), self.subset(hold)

  def _arrays(self) -> dict[str, np.ndarray]:
    return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in _META}

  def save(self, path: str | os.PathLike) -> Path:
    """One artifact (`artifact.save`): the arrays, with the env spec, `meta` and the env's identity
    (`identity.of_spec`) as its meta."""
    spec = self.spec
    meta = {"spec": spec.to_dict(), "meta": self.meta, **identity.of_spec(spec), **self.identity}
    return artifact.save(path, self._arrays(), meta, kind=KIND)

  @classmethod
  def load(cls, path: str | os.PathLike) -> "Transitions":
    """Reads `save`'s file (or the earlier layout, whose spec_json/meta_json entries load as meta);
    a file without a recorded fingerprint gives `spec_fingerprint` None. A file holding a NaN or
    infinity is refused (ValueError naming the array and the first row): the CI tests and the NCM
    need finite data."""
    data = artifact.read(path, cls._from_parts, "transitions file", KIND)
    for name in ("obs", "action", "next_obs", "rewards", "returns"):
      bad = ~np.isfinite(getattr(data, name))
      if bad.any():
        rows = np.flatnonzero(bad.reshape(len(bad), -1).any(axis=1))
        raise ValueError(
          f"{path}: {int(bad.sum())} non-finite value(s) in {name} (first in row {int(rows[0])} of "
          f"{len(bad)}); discovery and the NCM need finite data"
        )
    return data

  @classmethod
  def _from_parts(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> "Transitions":
    fields = {f.name: arrays[f.name] for f in dataclasses.fields(cls) if f.name not in _META}
    recorded = identity.record(meta).get(identity.FINGERPRINT)
    spec = EnvSpec.from_dict(meta["spec"])
    return cls(spec=spec, meta=meta["meta"], spec_fingerprint=recorded, **fields)


def discounted_returns(rewards: np.ndarray, episode_end: np.ndarray, gamma: float) -> np.ndarray:
  """Discounted return-to-go per env stream.

  Args:
    rewards: [T, E, R] rewards over time for E parallel envs.
    episode_end: [T, E] True where the episode ended after this step (termination or truncation).
    gamma: discount.
  Returns:
    [T, E, R] returns; the return does not cross an episode end.
  """
  out = np.zeros_like(rewards, dtype=np.float64)
  running = np.zeros(rewards.shape[1:], np.float64)
  for t in range(rewards.shape[0] - 1, -1, -1):
    running = rewards[t] + gamma * running * (1.0 - episode_end[t][..., None])
    out[t] = running
  return out.astype(np.float32)
