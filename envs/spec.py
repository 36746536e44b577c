"""The static description of an environment: sizes, timing and the names of every variable.

The causal graph, the datasets and the explanations are all read through these names, so every
registered env must provide them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any


@dataclasses.dataclass(frozen=True)
class EnvSpec:
  """What the rest of the pipeline needs to know about an env, without building it.

  Attributes:
    name: registry name.
    obs_size: observation length; the observation *is* the state vector s_t of the causal model.
    action_size: action length; actions live in [action_low, action_high].
    dt: seconds of simulated time per env step (policy step).
    state_names: one human-readable name per observation dimension.
    action_names: one name per action dimension.
    reward_names: the reward components; the env's reward is their sum.
    episode_length: default episode length in env steps used for training and evaluation.
    config: the resolved construction options (registry overrides included).
  """

  name: str
  obs_size: int
  action_size: int
  dt: float
  state_names: tuple[str, ...]
  action_names: tuple[str, ...]
  reward_names: tuple[str, ...]
  episode_length: int = 1000
  action_low: float = -1.0
  action_high: float = 1.0
  config: dict[str, Any] = dataclasses.field(default_factory=dict, compare=False, hash=False)

  def __post_init__(self):
    if len(self.state_names) != self.obs_size:
      raise ValueError(
        f"{self.name}: {len(self.state_names)} state names for obs_size {self.obs_size}"
      )
    if len(self.action_names) != self.action_size:
      raise ValueError(
        f"{self.name}: {len(self.action_names)} action names for action_size {self.action_size}"
      )
    for kind, names in (
      ("state", self.state_names),
      ("action", self.action_names),
      ("reward", self.reward_names),
    ):
      if len(set(names)) != len(names):
        raise ValueError(f"{self.name}: duplicate {kind} names")

  @property
  def num_rewards(self) -> int:
    return len(self.reward_names)

  @property
  def input_names(self) -> tuple[str, ...]:
    """Inputs of the causal model: the state s_t, then the action a_t."""
    return self.state_names + self.action_names

  @property
  def output_names(self) -> tuple[str, ...]:
    """Outputs of the causal model: the next state s_t+1 (prefixed `next_`), then the reward components."""
    return tuple(f"next_{n}" for n in self.state_names) + self.reward_names

  def to_dict(self) -> dict[str, Any]:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "EnvSpec":
    d = dict(d)
    for key in ("state_names", "action_names", "reward_names"):
      d[key] = tuple(d[key])
    return cls(**d)

  def fingerprint(self) -> str:
    """12 hex digits of the SHA-256 of this spec's canonical JSON: the env's identity.

    It covers everything that makes data of two envs interchangeable: the name, the sizes, the
    variable names, the action bounds, dt, the episode length and the resolved `config` (the
    construction options, physics options such as hopper's `model` included). Two builds of the
    same env with the same options give the same fingerprint, in any process; any difference in
    these fields gives another. A JSON round trip keeps it (tuples are hashed as lists and
    non-finite floats as their `str`, as `storage.jsonable` writes them), so the fingerprint of a
    spec read back from a file is that of the spec written. Every saved artifact records it
    (`c2net_jax.identity`), and loaders that combine artifacts compare it.
    """
    text = json.dumps(_canonical(dataclasses.asdict(self)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]

  def compatible_with(self, other: "EnvSpec") -> list[str]:
    """Differences that make a policy or model trained on `self` unusable on `other` (empty = ok)."""
    problems = []
    for field in ("name", "obs_size", "action_size", "state_names", "action_names", "reward_names"):
      a, b = getattr(self, field), getattr(other, field)
      if a != b:
        if isinstance(a, tuple):
          problems.append(f"{field} differ")
        else:
          problems.append(f"{field}: {a!r} != {b!r}")
    # The env's options (physics backend, model, reward weights, ...): those both record must agree
    # (a spec written before an option existed does not record it).
    mine, theirs = _canonical(dict(self.config)), _canonical(dict(other.config))
    for key in sorted(set(mine) & set(theirs)):
      if mine[key] != theirs[key]:
        problems.append(f"{key}: {mine[key]!r} != {theirs[key]!r}")
    return problems


def _canonical(x: Any) -> Any:
  """`x` as the plain JSON values it is written as (see `EnvSpec.fingerprint`)."""
  if isinstance(x, dict):
    return {str(k): _canonical(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_canonical(v) for v in x]
  if hasattr(x, "tolist") and hasattr(x, "shape"):  # NumPy or JAX arrays and scalars
    return _canonical(x.tolist())
  if isinstance(x, float) and not math.isfinite(x):
    return str(x)
  return x


def check_options(env_name: str, overrides: dict, allowed) -> None:
  """Raises a ValueError naming the unknown options of `env_name` and listing the known ones."""
  unknown = sorted(set(overrides) - set(allowed))
  if unknown:
    raise ValueError(f"{env_name}: unknown option(s) {unknown}; known options: {sorted(allowed)}")
