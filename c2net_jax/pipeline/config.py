"""`PipelineConfig`: the stage configs of one pipeline run, composed, plus what ties them together."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from c2net_jax import storage
from c2net_jax.collect import CollectConfig
from c2net_jax.discover import DiscoverConfig
from c2net_jax.evaluate.rollout import EvalConfig
from c2net_jax.evaluate.sweep import SweepConfig
from c2net_jax.ncm import NCMConfig
from c2net_jax.pipeline import presets
from c2net_jax.ncm.head import HeadConfig, check_state_weights

# The sub-configs, by field name.
SECTIONS = {
  "collect": CollectConfig,
  "discover": DiscoverConfig,
  "ncm": NCMConfig,
  "head": HeadConfig,
  "eval": EvalConfig,
  "sweep": SweepConfig,
}


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
  """The whole method's options: each stage's own config, plus the run's env, algo and seed.

  `seed` seeds every stage (the stage configs' own `seed` fields are set from it). `preset` names
  the budget the config was built from (`for_preset`); the resolved values are what count.
  `policy`: a trained run or compact baseline directory (`c2net export`) to correct instead of
  training one: the train stage then records that policy (keyed by its run.json) and trains
  nothing; its env and algo must be `env` and `algo`. It may also be a file of params saved with
  `brax.io.model.save_params`, its network described by its sidecar and `policy_network`
  (`policy.BraxPolicyConfig` fields; its env and algo default to `env` and `algo`): the train stage
  keeps a copy with its full sidecar (keyed by the file's bytes and the network).
  `train_overrides`: `TrainConfig` overrides of the train stage. `ncm_seeds`: NCMs fitted
  (vmapped) and averaged. `state_weights`: with eval
  mode "state", "exact" (the NCM's W(s) at every step) or "head" (a `ncm.head.WeightHead`
  distilled from the NCM in stage `head`, about the cost of mode precomputed). `controls`: the
  sweep also runs placebo weightings (`c2net_jax.evaluate.controls`) in the same call (mode precomputed).
  `devices`: local devices the training, the collection and the sweep are split over (0: all;
  `mesh.mesh_for`); the same numbers to float tolerance, so it does not key any stage. `env_chunk`:
  the sweep steps the envs of each arm in sequential chunks of this many (None: all at once;
  `evaluate.make_paired_rollout`), for batches too large for device memory; it keys no stage either.
  `arm_chunk`: the sweep runs its arms in groups of this many, each written as it finishes, so a
  killed sweep resumes at its first unfinished group (`evaluate.rollout.run_arms`); it keys no stage.
  The sweep's policy is `eval.policy_mode` ("deterministic" or "stochastic"; collect always uses
  the deterministic policy plus its own exploration noise). `explain`: the report page explains one
  decision (a policy rollout and a Jacobian of the NCM: two compiles, most of the report's time);
  False leaves it out (`c2net report RUN --force` adds it later). It keys no stage.
  """

  env: str = "hopper"
  algo: str = "ppo"
  preset: str = "smoke"
  seed: int = 0
  policy: str | None = None
  policy_network: dict[str, Any] = dataclasses.field(default_factory=dict)
  train_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
  collect: CollectConfig = CollectConfig()
  discover: DiscoverConfig = DiscoverConfig()
  ncm: NCMConfig = NCMConfig()
  ncm_seeds: int = 1
  head: HeadConfig = HeadConfig()
  eval: EvalConfig = EvalConfig()
  sweep: SweepConfig = SweepConfig()
  state_weights: str = "exact"
  controls: bool = False
  devices: int = 1
  env_chunk: int | None = None
  arm_chunk: int | None = None
  explain: bool = True

  def __post_init__(self):
    for name in SECTIONS:  # every stage runs with the run's seed
      sub = getattr(self, name)
      if hasattr(sub, "seed") and sub.seed != self.seed:
        object.__setattr__(self, name, dataclasses.replace(sub, seed=self.seed))
    if self.algo not in ("ppo", "sac"):
      raise ValueError(f"unknown algo {self.algo!r}; algos: ppo, sac")
    if (
      isinstance(self.ncm_seeds, bool) or not isinstance(self.ncm_seeds, int) or self.ncm_seeds < 1
    ):
      raise ValueError(f"ncm_seeds must be an integer >= 1, got {self.ncm_seeds!r}")
    if isinstance(self.devices, bool) or not isinstance(self.devices, int) or self.devices < 0:
      raise ValueError(
        f"devices must be an integer >= 0 (0: all local devices), got {self.devices!r}"
      )
    from c2net_jax.evaluate.rollout import check_env_chunk

    check_env_chunk(self.env_chunk, self.eval.num_envs)
    if self.arm_chunk is not None and (
      isinstance(self.arm_chunk, bool) or not isinstance(self.arm_chunk, int) or self.arm_chunk < 1
    ):
      raise ValueError(f"arm_chunk must be an integer >= 1 or null, got {self.arm_chunk!r}")
    if not isinstance(self.explain, bool):
      raise ValueError(f"explain must be true or false, got {self.explain!r}")
    if self.policy is not None:
      check_policy_dir(self.policy, self.env, self.algo, self.policy_network)
    elif self.policy_network:
      raise ValueError("policy_network describes a Brax-saved policy file given as policy")
    check_state_weights(self.state_weights, self.eval.mode)
    if self.controls and self.eval.mode != "precomputed":
      raise ValueError("controls run with mode 'precomputed' only")

  @classmethod
  def for_preset(
    cls, env: str, algo: str = "ppo", preset: str = "smoke", **overrides: Any
  ) -> "PipelineConfig":
    """The config of `preset` for `env`, updated by `overrides`: top-level fields, a stage's
    fields as a dict (`ncm={"epochs": 3}`) or as dotted names (`**{"ncm.epochs": 3}`)."""
    resolved = presets.merge(presets.preset(preset, env), nest(overrides))
    return cls.from_dict({**resolved, "env": env, "algo": algo, "preset": preset})

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "PipelineConfig":
    """The config from nested plain values (as `for_preset` resolves them or pipeline_config.json
    holds them); unknown fields are a ValueError naming them."""
    fields = {f.name for f in dataclasses.fields(cls)}
    if unknown := sorted(set(d) - fields):
      raise ValueError(
        f"unknown pipeline option(s) {unknown}; options: {', '.join(sorted(fields))}"
      )
    kwargs = dict(d)
    for name, sub_cls in SECTIONS.items():
      if name in kwargs and isinstance(kwargs[name], dict):
        sub = kwargs[name]
        sub_fields = {f.name for f in dataclasses.fields(sub_cls)}
        if unknown := sorted(set(sub) - sub_fields):
          raise ValueError(
            f"unknown {name} option(s) {unknown}; options: {', '.join(sorted(sub_fields))}"
          )
        tuples = {k: tuple(v) for k, v in sub.items() if isinstance(v, list)}
        kwargs[name] = sub_cls(**{**sub, **tuples})
    return cls(**kwargs)

  def to_dict(self) -> dict[str, Any]:
    return storage.jsonable(self)


def nest(overrides: dict[str, Any]) -> dict[str, Any]:
  """Dotted override names (`"ncm.epochs"`) as nested dicts; other entries as they are."""
  out: dict[str, Any] = {}
  for key, value in overrides.items():
    if "." in key:
      section, field = key.split(".", 1)
      if section not in SECTIONS or "." in field:
        raise ValueError(f"unknown pipeline option {key!r}; stage sections: {', '.join(SECTIONS)}")
      out.setdefault(section, {})[field] = value
    elif isinstance(value, dict) and isinstance(out.get(key), dict):
      out[key].update(value)
    else:
      out[key] = value
  return out


def policy_run(path: str | Path) -> dict[str, Any]:
  """The run.json of a finished run or compact baseline given as `--policy`; ValueError otherwise."""
  run_json = Path(path) / "run.json"
  if not run_json.is_file():
    raise ValueError(
      f"--policy {path}: not a finished c2net train run or compact baseline (no run.json)"
    )
  return storage.read_json(run_json)


def check_policy_dir(
  path: str | Path, env: str, algo: str, network: dict[str, Any] | None = None
) -> None:
  """ValueError unless `path` is a finished run (or compact baseline) of `env` with `algo`, trained
  on the env as the pipeline builds it (its registered options), or a Brax-saved policy file whose
  network (its sidecar and `network`, env and algo defaulting to `env` and `algo`) is one of `algo`
  for `env` that its params fit."""
  import envs
  from c2net_jax.training import policy as policy_lib

  if policy_lib.policy_format(path) == "brax":
    config = policy_lib.brax_policy_config(path, network, defaults={"env": env, "algo": algo})
    if (config.env, config.algo) != (env, algo):
      raise ValueError(
        f"--policy {path} holds a {config.env}/{config.algo} policy, not {env}/{algo}"
      )
    policy_lib.load_brax_params(path, config, envs.spec(env))
    return
  if network:
    raise ValueError(f"--policy-network describes a Brax-saved policy file; {path} is a run")
  run = policy_run(path)
  if (run.get("env"), run.get("algo")) != (env, algo):
    raise ValueError(
      f"--policy {path} holds a {run.get('env')}/{run.get('algo')} policy, not {env}/{algo}"
    )
  policy_lib.run_spec(Path(path), envs.spec(env))
