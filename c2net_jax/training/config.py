"""What the train stage trains: `TrainConfig`, a preset (`presets`) plus overrides, resolved to
the training loop's keyword arguments and checked once."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

from c2net_jax.training.options import check_options
from c2net_jax.training.presets import ALGOS, EVAL_EVERY, PRESETS


def _is_count(value: Any, minimum: int) -> bool:
  return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """What to train. `overrides` replace preset entries (Brax `ppo.train` / `sac.train` argument names).

  `num_evals`: Brax's count of evaluations over the budget; training runs `num_evals - 1` epochs.
  `eval_every`: the evaluations during training (Brax's evaluator: the stochastic policy over the
  preset's `num_eval_envs` full episodes) run at step 0, after every that many epochs and after the
  last; None takes the preset's (`presets.EVAL_EVERY`). Skipping evaluations changes neither
  the trained parameters nor the saved loop state. `checkpoint_every`: save a checkpoint every that
  many epochs (and always at the last one); snapshots are picked among the saved steps.
  `final_eval_episodes`: once trained, the final policy's deterministic return over that many full
  episodes (`evaluate.run_returns`, the sweep's uncorrected rollout) goes into run.json as
  `final_return`; 0 skips it.
  """

  env: str
  algo: str = "ppo"
  preset: str = "smoke"
  seed: int = 0
  num_evals: int = 11
  eval_every: int | None = None
  checkpoint_every: int = 1
  snapshot_fractions: tuple[float, ...] = (0.1, 0.25, 0.5)
  final_eval_episodes: int = 64
  overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
  env_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    if self.algo not in ALGOS:
      raise ValueError(f"unknown algo {self.algo!r}; known algos: {', '.join(ALGOS)}")
    if self.num_evals < 2:
      raise ValueError("num_evals must be >= 2 (one initial, one final evaluation)")
    if self.eval_every is None:
      object.__setattr__(self, "eval_every", EVAL_EVERY.get(self.preset, 1))
    if not _is_count(self.eval_every, 1):
      raise ValueError(f"eval_every must be an integer >= 1 (epochs), got {self.eval_every!r}")
    if self.checkpoint_every < 1:
      raise ValueError("checkpoint_every must be >= 1")
    if self.final_eval_episodes != 0 and self.final_eval_episodes < 2:
      raise ValueError("final_eval_episodes must be 0 (none) or >= 2")

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
    """The inverse of `storage.write_json(..., config)` (as stored in a run's config.json)."""
    d = dict(d)
    d["snapshot_fractions"] = tuple(d.get("snapshot_fractions", cls.snapshot_fractions))
    return cls(**d)

  def brax_kwargs(self) -> dict[str, Any]:
    """The resolved keyword arguments of the training loop (Brax's names; see `options`)."""
    base_env = preset_env(self.env)
    key = (base_env, self.algo, self.preset)
    if key not in PRESETS:
      have = sorted(f"{a}/{p}" for (e, a, p) in PRESETS if e == base_env)
      raise ValueError(
        f"no {self.preset!r} preset for {self.env} with {self.algo}; "
        + (
          f"presets for {self.env}: {', '.join(have)}"
          if have
          else f"envs with presets: {', '.join(sorted({e for e, _, _ in PRESETS}))}"
        )
      )
    base = dict(PRESETS[key])
    check_options(self.algo, self.overrides)
    base.update(self.overrides)
    base["seed"] = self.seed
    base["num_evals"] = self.num_evals
    return base


def preset_env(env: str) -> str:
  """The env name `PRESETS` keys `env`'s presets under: "causal_chain" for both causal chains,
  "playground" for every MuJoCo Playground task, else the name itself."""
  if env.startswith("causal_chain"):
    return "causal_chain"
  return "playground" if env.startswith("playground:") else env


def check_seeds(seeds: Sequence[int]) -> None:
  """ValueError unless `seeds` (training seeds side by side, `train.train_seeds`) are two or more
  different seeds."""
  if len(seeds) < 2 or len(set(seeds)) != len(seeds):
    raise ValueError(f"--seeds needs two or more different seeds, got {list(seeds)}")


def _fits(value: Any, default: Any) -> bool:
  """Whether `value` can stand for an env option whose default is `default` (None: any value)."""
  if default is None:
    return True
  if isinstance(default, bool) or isinstance(value, bool):
    return isinstance(value, bool) and isinstance(default, bool)
  if isinstance(default, float):
    return isinstance(value, (int, float))
  if isinstance(default, (list, tuple)):
    return isinstance(value, list)
  return isinstance(value, type(default))


def check_env_overrides(env: str, overrides: dict[str, Any]) -> dict[str, Any]:
  """`overrides` of env `env`'s options (`TrainConfig.env_overrides`), checked before any work: a
  ValueError for an unknown option or a value of another type than its default. An integer given
  for a float option comes back as a float, the value config.json then records."""
  import envs

  defaults = envs.spec(env).config
  out = {}
  for key, value in overrides.items():
    if key not in defaults:
      raise ValueError(f"{env}: unknown env option {key!r}; known options: {sorted(defaults)}")
    default = defaults[key]
    if not _fits(value, default):
      kind = type(default).__name__
      raise ValueError(
        f"{env}: env option {key} takes a {kind} (default {default!r}), got {value!r}"
      )
    out[key] = float(value) if isinstance(default, float) else value
  try:
    envs.spec(env, **out)  # the env's own checks
  except TypeError as e:
    raise ValueError(f"{env}: env options {out}: {e}") from None
  return out
