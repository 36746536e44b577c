"""Trained policies: loading a `c2net train` run's checkpoints, or params saved the Brax way, as
pure, jittable policy functions. Every command's `--policy` is read here (`load_policy`).

A run directory (see `c2net_jax.training.train`) holds `spec.json`, `config.json`, `checkpoints/{step:012d}/`
(Brax's orbax params + network config) and, once finished, `run.json`. A compact baseline
(`c2net export`) has the same layout with only its snapshot and final checkpoints, params only, so
everything here reads both.

A Brax-saved policy is a file written by `brax.io.model.save_params(path, params)` with the params
that Brax's PPO or SAC `train` returns ((normalizer, policy[, value]) params). The file holds no
network description, so one is given as a `BraxPolicyConfig` (the env, the algorithm, observation
normalisation and Brax's `network_factory_kwargs`): in a JSON sidecar `<file>.json` beside it, or
as `key=value` options (`parse_policy_network`, the CLI's `--policy-network`), which override the
sidecar. The policy network's hidden layer sizes, when not given, are read off the params' shapes.
The file is a pickle, as Brax writes it: load only files you trust.

A corrected policy is the `corrected_policy.npz` that `export.export_corrected` writes (or its
directory): the base policy's inference params, its network, W and the correction, no pickle;
`load_corrected` (and so `load_policy`) gives the corrected policy function, which acts as the sweep
arm it was exported from.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import logging
import sys
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax import storage
from c2net_jax.evaluate import correct as correct_lib
from c2net_jax.training.checkpoint import resume_steps
from envs.spec import EnvSpec


def network_factory(algo: str):
  """(Brax's network factory, its make_inference_fn) for "ppo" or "sac"."""
  if algo == "ppo":
    from brax.training.agents.ppo import networks

    return networks.make_ppo_networks, networks.make_inference_fn
  from brax.training.agents.sac import networks

  return networks.make_sac_networks, networks.make_inference_fn


def run_spec(run_dir: Path, expect_spec: EnvSpec | None = None) -> EnvSpec:
  """The env spec a run was trained on; a ValueError naming the differences if it does not fit `expect_spec`."""
  spec = EnvSpec.from_dict(storage.read_json(run_dir / "spec.json"))
  problems = [] if expect_spec is None else spec.compatible_with(expect_spec)
  if problems:
    on = (
      f"{spec.name} with other env options than {expect_spec.name} has here"
      if spec.name == expect_spec.name
      else f"{spec.name}, not usable on {expect_spec.name}"
    )
    raise ValueError(f"policy in {run_dir} was trained on {on}: " + "; ".join(problems))
  return spec


def run_env(run_dir: str | Path, network: Mapping[str, Any] | str | None = None):
  """The env a run (or compact baseline) was trained on: its registered name with the env options
  its config.json records (`TrainConfig.env_overrides`), checked against its spec.json. For a
  Brax-saved policy, its env with the registered options (`brax_policy_config`)."""
  import envs

  fmt = policy_format(run_dir)
  if fmt == "brax":
    return envs.make(brax_policy_config(run_dir, network).env)
  if fmt == "corrected":
    spec = EnvSpec.from_dict(read_meta(run_dir)["spec"])
    env = envs.make(spec.name)
    problems = spec.compatible_with(env.spec)
    if problems:
      raise ValueError(f"the corrected policy {run_dir} acts in another {spec.name}: {problems}")
    return env
  run_dir = Path(run_dir)
  spec = EnvSpec.from_dict(storage.read_json(run_dir / "spec.json"))
  config = run_dir / "config.json"
  train = storage.read_json(config).get("train", {}) if config.is_file() else {}
  env = envs.make(spec.name, **(train.get("env_overrides") or {}))
  run_spec(run_dir, env.spec)
  return env


def checkpoint_steps(run_dir: str | Path) -> list[int]:
  ckpt = Path(run_dir) / "checkpoints"
  if not ckpt.is_dir():
    return []
  # A checkpoint is complete once Brax has written its network config beside the orbax params.
  return sorted(
    int(p.name) for p in ckpt.iterdir() if p.name.isdigit() and any(p.glob("*_network_config.json"))
  )


def resolve_step(run_dir: str | Path, step: int | str | None = None) -> int:
  """The checkpoint step that `load_policy(run_dir, step)` loads: `step` itself, the step of snapshot
  fraction `step` (e.g. "0.25", from run.json), or the latest (None); ValueError if there is none.
  The latest of an unfinished training run (a killed or still running `c2net train`: checkpoints
  with loop states, no run.json) is refused: that policy is not the run's result, so its step must
  be asked for."""
  run_dir = Path(run_dir)
  steps = checkpoint_steps(run_dir)
  if not steps:
    raise FileNotFoundError(f"{run_dir} has no checkpoints yet")
  if step is None:
    if not (run_dir / "run.json").exists() and resume_steps(run_dir / "checkpoints"):
      raise ValueError(
        f"{run_dir} is an unfinished training run (newest checkpoint at step {steps[-1]}): finish "
        f"it with `c2net train --resume {run_dir}`, or choose that checkpoint with --step {steps[-1]}"
      )
    return steps[-1]
  if isinstance(step, str) and not step.isdigit():
    run = storage.read_json(run_dir / "run.json") if (run_dir / "run.json").exists() else {}
    snaps = run.get("snapshots", {})
    if step not in snaps or snaps[step] is None:
      raise ValueError(f"no snapshot {step!r} in {run_dir}; snapshots: {sorted(snaps)}")
    return int(snaps[step])
  if int(step) not in steps:
    raise ValueError(f"no checkpoint at step {int(step)} in {run_dir}; steps: {steps}")
  return int(step)


def network_from_checkpoint(path: Path, algo: str, spec: EnvSpec):
  """Rebuilds the Brax networks of a checkpoint.

  Brax 0.14.2's own `checkpoint.load_config` fails on the configs it writes (a `None` kernel-init
  name raises KeyError and the observation size is stored as an unserialisable spec), so the
  network is rebuilt here from the JSON and the env spec.
  """
  from brax.training import networks as brax_networks
  from brax.training.acme import running_statistics

  cfg = json.loads((path / f"{algo}_network_config.json").read_text())
  kwargs = dict(cfg["network_factory_kwargs"])
  if "activation" in kwargs:
    kwargs["activation"] = brax_networks.ACTIVATION[kwargs["activation"]]
  for key in [k for k in kwargs if k.endswith("kernel_init_fn")]:
    if kwargs[key] is None:
      del kwargs[key]
    else:
      kwargs[key] = brax_networks.KERNEL_INITIALIZER[kwargs[key]]
  normalize = running_statistics.normalize if cfg["normalize_observations"] else (lambda x, y: x)
  factory = network_factory(algo)[0]
  return factory(spec.obs_size, spec.action_size, preprocess_observations_fn=normalize, **kwargs)


def _drop_closed_loop_reports() -> None:
  """Once a restore fails, orbax's still pending tensorstore reads call back into its closed event
  loop, and Python reports each as an unraisable "Event loop is closed" RuntimeError (tens of
  tracebacks that say nothing the restore's own error does not); this hook drops those reports."""
  previous = sys.unraisablehook
  if getattr(previous, "drops_closed_loop", False):
    return

  def hook(unraisable):
    e = unraisable.exc_value
    if not (isinstance(e, RuntimeError) and str(e) == "Event loop is closed"):
      previous(unraisable)

  hook.drops_closed_loop = True  # type: ignore[attr-defined]
  sys.unraisablehook = hook


def load_params(path: str | Path) -> Any:
  """The params of the Brax checkpoint directory `path`; a ValueError of one line naming it when
  they do not load (a truncated, damaged or missing file), with orbax's warnings, logging and
  event-loop noise kept off the terminal."""
  from brax.training import checkpoint as brax_checkpoint

  import gc
  import warnings

  path = Path(path).resolve()  # orbax restores from absolute paths only
  _drop_closed_loop_reports()
  loggers = [logging.getLogger(name) for name in ("absl", "asyncio")]
  levels = [logger.level for logger in loggers]
  for logger in loggers:
    logger.setLevel(logging.CRITICAL)
  try:
    with warnings.catch_warnings():
      warnings.simplefilter("ignore")  # orbax's notes on how it restores
      return brax_checkpoint.load(path)
  except Exception as e:
    gc.collect()  # the failed restore's tasks, whose "exception was never retrieved" stays unlogged
    why = " ".join(str(e).split()) or type(e).__name__
    raise ValueError(
      f"checkpoint {path}: its params do not load (truncated or damaged?): "
      + (why if len(why) <= 240 else why[:240] + "...")
    ) from None
  finally:
    for logger, level in zip(loggers, levels):
      logger.setLevel(level)


def check_params(run_dir: str | Path, step: int | str | None = None) -> None:
  """Reads the params `load_policy(run_dir, step)` loads, so that a damaged checkpoint is named
  before any work (ValueError, as `load_params`)."""
  load_params(Path(run_dir) / "checkpoints" / f"{resolve_step(run_dir, step):012d}")


def drop_unloadable_checkpoints(run_dir: str | Path, notify: Callable[[str], None]) -> list[int]:
  """Before a resume: passes over the newest resumable checkpoints of the run whose params do not
  load (as `c2net_jax.training.train` passes over a damaged loop state) by removing them, as long as an
  earlier resumable checkpoint remains; the run redoes them from there. `notify` gets one line for
  each. Returns the steps removed."""
  import shutil

  ckpt = Path(run_dir) / "checkpoints"
  steps, dropped = resume_steps(ckpt), []
  for i in range(len(steps) - 1, 0, -1):
    try:
      load_params(ckpt / f"{steps[i]:012d}")
      break
    except ValueError as e:
      notify(f"{e}; resuming from the checkpoint at step {steps[i - 1]} (it is redone)")
      shutil.rmtree(ckpt / f"{steps[i]:012d}")
      dropped.append(steps[i])
  return dropped


# A pure, jittable policy: (params, obs, key) -> action in [-1, 1].
PolicyFn = Callable[[Any, jax.Array, jax.Array], jax.Array]

# How `load_policy` turns Brax's policy distribution (a Gaussian squashed by tanh, for PPO and SAC)
# into actions. "deterministic": its mode, tanh(mean), the key unused (the default). "stochastic": a
# sample tanh(mean + std * eps), eps drawn from the key, as Brax's own training evaluation does
# (`deterministic_eval=False`). An under-trained policy can score very differently under the two.
POLICY_MODES = ("deterministic", "stochastic")


def check_policy_mode(policy_mode: str) -> str:
  if policy_mode not in POLICY_MODES:
    raise ValueError(
      f"unknown policy mode {policy_mode!r}; policy modes: {', '.join(POLICY_MODES)}"
    )
  return policy_mode


def load_policy(
  run_dir: str | Path,
  step: int | str | None = None,
  expect_spec: EnvSpec | None = None,
  policy_mode: str = "deterministic",
  network: Mapping[str, Any] | str | None = None,
) -> tuple[PolicyFn, Any, EnvSpec]:
  """Loads a trained policy.

  Args:
    run_dir: a `c2net train` run directory (or compact baseline), or a file of params saved with
      `brax.io.model.save_params` (see the module docstring).
    step: a checkpoint step, a snapshot fraction such as "0.25", or None for the latest (run
      directories only).
    expect_spec: if given, the run's env spec must match it (else ValueError naming the difference).
    policy_mode: "deterministic" (the distribution's mode, tanh of the Gaussian mean) or
      "stochastic" (a sample from Brax's policy distribution drawn with `key`); see `POLICY_MODES`.
    network: a Brax-saved policy's `BraxPolicyConfig` fields (a dict, or `key=value` text as
      `parse_policy_network` reads it), over those of its sidecar.
  Returns:
    (policy_fn, params, spec): `policy_fn(params, obs, key)` is pure and jittable: the same key gives
    the same action; in mode "deterministic" the key is ignored. `policy_fn.policy_mode` names the mode.
  """
  check_policy_mode(policy_mode)
  fmt = policy_format(run_dir)
  if fmt == "corrected":
    if step is not None or network:
      raise ValueError(f"{run_dir} is a corrected policy: --step and --policy-network do not apply")
    recorded = read_meta(run_dir)["policy"]["policy_mode"]
    if recorded != policy_mode:
      raise ValueError(
        f"the corrected policy {run_dir} was exported with the {recorded} policy, not {policy_mode}"
      )
    return load_corrected(run_dir, expect_spec)
  if fmt == "brax":
    if step is not None:
      raise ValueError(f"--step applies to c2net train runs; {run_dir} is a Brax-saved policy file")
    config = brax_policy_config(run_dir, network)
    spec = _registered_spec(config, expect_spec, run_dir)
    params = load_brax_params(run_dir, config, spec)
    factory = network_factory(config.algo)
    return _policy_fn(factory[1](brax_network(config, spec)), policy_mode), params, spec
  if network:
    raise ValueError(f"--policy-network applies to Brax-saved policy files; {run_dir} is a run")
  run_dir = Path(run_dir).resolve()  # orbax restores from absolute paths only
  if not (run_dir / "spec.json").exists() or not (run_dir / "config.json").exists():
    raise FileNotFoundError(f"{run_dir} is not a c2net train run (no spec.json/config.json)")
  spec = run_spec(run_dir, expect_spec)
  algo = storage.read_json(run_dir / "config.json")["train"]["algo"]
  chosen = resolve_step(run_dir, step)
  path = run_dir / "checkpoints" / f"{chosen:012d}"
  network = network_from_checkpoint(path, algo, spec)
  params = load_params(path)
  return _policy_fn(network_factory(algo)[1](network), policy_mode), params, spec


def _policy_fn(make_inference: Callable, policy_mode: str) -> PolicyFn:
  """The pure policy of Brax's `make_inference_fn(networks)`, its actions clipped to [-1, 1]."""
  deterministic = policy_mode == "deterministic"

  def policy_fn(params, obs, key):
    # The (normalizer, policy) params are all inference reads (SAC's unpacks exactly these two).
    action, _ = make_inference(tuple(params[:2]), deterministic=deterministic)(obs, key)
    return jnp.clip(action, -1.0, 1.0)  # a `normal` policy's Gaussian is not squashed by tanh

  policy_fn.policy_mode = policy_mode  # type: ignore[attr-defined]  (checked by evaluate.make_paired_rollout)
  return policy_fn


# --- policies saved the Brax way (`brax.io.model.save_params`) ----------------------------------------

POLICY_FORMATS = ("run", "brax", "corrected")
# The shorthand of `parse_policy_network`: "hidden" is the policy network's hidden layer sizes
# (Brax's `policy_hidden_layer_sizes` for PPO, `hidden_layer_sizes` for SAC).
_ALIASES = {"normalize": "normalize_observations"}
_HIDDEN = {"ppo": "policy_hidden_layer_sizes", "sac": "hidden_layer_sizes"}


def policy_format(path: str | Path) -> str:
  """The format of a `--policy`: "corrected" for a corrected policy (`corrected.export_corrected`'s
  directory or its .npz), "run" for another directory (a `c2net train` run or compact baseline),
  "brax" for another file (params saved with `brax.io.model.save_params`); FileNotFoundError for
  none of these."""
  path = Path(path)
  if path.exists() and is_corrected(path):
    return "corrected"
  if path.is_dir():
    return "run"
  if path.is_file():
    return "brax"
  raise FileNotFoundError(f"--policy {path}: no such run directory or Brax-saved params file")


def sidecar_path(path: str | Path) -> Path:
  """Where a Brax-saved policy's `BraxPolicyConfig` is read from: `<file>.json`."""
  return Path(f"{path}.json")


@dataclasses.dataclass(frozen=True)
class BraxPolicyConfig:
  """The network of a Brax-saved policy, which its params file does not describe.

  `env`: the registered env it acts in (built with its registered options). `algo`: "ppo" or "sac".
  `normalize_observations`: whether the network normalises observations with the saved normalizer
  params (Brax's option of the same name; True is right for params trained either way, since a
  normalizer that never ran is the identity). `network_factory_kwargs`: keyword arguments of
  Brax's `make_ppo_networks` / `make_sac_networks` (their names; an activation or initialiser by
  name, as Brax's checkpoints write them), e.g. {"policy_hidden_layer_sizes": [64, 64]}.
  """

  env: str
  algo: str
  normalize_observations: bool = True
  network_factory_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    if not isinstance(self.env, str) or not self.env:
      raise ValueError(f"a Brax-saved policy needs its env (env=NAME), got {self.env!r}")
    if self.algo not in _HIDDEN:
      raise ValueError(
        f"a Brax-saved policy's algo must be ppo or sac (algo=...), got {self.algo!r}"
      )
    if not isinstance(self.normalize_observations, bool):
      raise ValueError(
        f"normalize_observations must be true or false, got {self.normalize_observations!r}"
      )
    kwargs = dict(self.network_factory_kwargs)
    allowed = set(inspect.signature(network_factory(self.algo)[0]).parameters) - {
      "observation_size",
      "action_size",
      "preprocess_observations_fn",
    }
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
      raise ValueError(
        f"unknown {self.algo} network option(s) {unknown}; options: {', '.join(sorted(allowed))}"
      )
    for key, value in kwargs.items():
      if key.endswith("layer_sizes"):
        if (
          not isinstance(value, (list, tuple))
          or not value
          or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value)
        ):
          raise ValueError(f"{key} must be a list of layer sizes >= 1, got {value!r}")
        kwargs[key] = [int(v) for v in value]
    object.__setattr__(self, "network_factory_kwargs", kwargs)

  def to_dict(self) -> dict[str, Any]:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: Mapping[str, Any]) -> "BraxPolicyConfig":
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - fields)
    if unknown:
      raise ValueError(
        f"unknown Brax policy field(s) {unknown}; fields: {', '.join(sorted(fields))}"
      )
    return cls(**d)


def _split_items(text: str) -> list[str]:
  """`text` split at the commas outside brackets."""
  items, depth, cur = [], 0, ""
  for ch in text:
    depth += ch in "[(" and 1 or (ch in "])" and -1 or 0)
    if ch == "," and depth == 0:
      items.append(cur)
      cur = ""
    else:
      cur += ch
  return [i.strip() for i in items + [cur] if i.strip()]


def parse_policy_network(text: str | Mapping[str, Any] | None) -> dict[str, Any]:
  """`BraxPolicyConfig` fields from `key=value` text: "env=hopper,algo=sac,hidden=256x256,
  activation=relu,normalize=false" (values read as JSON where they parse; `hidden` is the policy's
  layer sizes, "64x64" or [64,64]; any other key not a `BraxPolicyConfig` field is one of Brax's
  `network_factory_kwargs`), or the path of a JSON file of the sidecar's form. A mapping is taken
  as it is."""
  if text is None:
    return {}
  if isinstance(text, Mapping):
    return dict(text)
  text = text.strip()
  if text.endswith(".json") and "=" not in text:
    path = Path(text)
    if not path.is_file():
      raise FileNotFoundError(f"--policy-network {text}: no such file")
    return _read_sidecar(path)
  out: dict[str, Any] = {}
  kwargs: dict[str, Any] = {}
  fields = {f.name for f in dataclasses.fields(BraxPolicyConfig)}
  for item in _split_items(text):
    key, sep, value = item.partition("=")
    key = _ALIASES.get(key.strip(), key.strip())
    if not sep or not key:
      raise ValueError(f"--policy-network: {item!r} is not of the form key=value")
    try:
      parsed = json.loads(value)
    except json.JSONDecodeError:
      parsed = value.strip()
    if key == "hidden":
      if isinstance(parsed, str):
        try:
          parsed = [int(v) for v in parsed.lower().split("x")]
        except ValueError:
          raise ValueError(f"--policy-network: hidden={value} is not like 64x64") from None
      elif isinstance(parsed, int):
        parsed = [parsed]
      kwargs["hidden"] = parsed
    elif key in fields and key != "network_factory_kwargs":
      out[key] = parsed
    else:
      kwargs[key] = parsed
  if kwargs:
    out["network_factory_kwargs"] = kwargs
  return out


def _read_sidecar(path: Path) -> dict[str, Any]:
  try:
    d = json.loads(path.read_text())
  except json.JSONDecodeError as e:
    raise ValueError(f"{path}: not JSON ({e})") from None
  if not isinstance(d, dict):
    raise ValueError(f"{path}: expected a JSON object of Brax policy fields")
  return d


def _merge_network(*layers: Mapping[str, Any]) -> dict[str, Any]:
  """Later layers override earlier ones; `network_factory_kwargs` merge key by key."""
  out: dict[str, Any] = {}
  for layer in layers:
    for key, value in layer.items():
      if key == "network_factory_kwargs":
        out[key] = {**out.get(key, {}), **dict(value)}
      else:
        out[key] = value
  return out


def brax_policy_fields(
  path: str | Path, network: Mapping[str, Any] | str | None = None
) -> dict[str, Any]:
  """The `BraxPolicyConfig` fields known for the Brax-saved policy `path`: its sidecar's, updated by
  `network` (unresolved: env or algo may be missing, `hidden` not yet named for the algo)."""
  sidecar = sidecar_path(path)
  return _merge_network(
    _read_sidecar(sidecar) if sidecar.is_file() else {}, parse_policy_network(network)
  )


def brax_policy_config(
  path: str | Path,
  network: Mapping[str, Any] | str | None = None,
  defaults: Mapping[str, Any] | None = None,
) -> BraxPolicyConfig:
  """The resolved `BraxPolicyConfig` of the Brax-saved policy `path`: its sidecar, updated by
  `network`, with `defaults` (e.g. the pipeline's env and algo) where neither sets a field, and the
  policy's hidden layer sizes read off the params when not given."""
  fields = _merge_network(dict(defaults or {}), brax_policy_fields(path, network))
  if "env" not in fields or "algo" not in fields:
    missing = " and ".join(k for k in ("env", "algo") if k not in fields)
    raise ValueError(
      f"the Brax-saved policy {path} needs its {missing}: give them as --policy-network "
      f"env=NAME,algo=ppo|sac (or --env/--algo where the command has them), or in {sidecar_path(path)}"
    )
  kwargs = dict(fields.get("network_factory_kwargs", {}))
  algo = fields["algo"]
  if "hidden" in kwargs:
    kwargs[_HIDDEN.get(algo, "hidden")] = kwargs.pop("hidden")
  if algo in _HIDDEN and _HIDDEN[algo] not in kwargs and _is_mlp(kwargs):
    sizes = _hidden_sizes(_read_params(path)[1])
    if sizes is not None:
      kwargs[_HIDDEN[algo]] = sizes
  return BraxPolicyConfig.from_dict({**fields, "network_factory_kwargs": kwargs})


def _is_mlp(kwargs: Mapping[str, Any]) -> bool:
  """Whether the policy network is Brax's plain MLP (a tanh-normal distribution), whose layers the
  params name hidden_0 ... hidden_n."""
  return kwargs.get("distribution_type", "tanh_normal") == "tanh_normal"


def _hidden_sizes(policy_params: Any) -> list[int] | None:
  """The hidden layer sizes of a Brax MLP's params ({"params": {"hidden_i": {"kernel", ...}}}); None
  when they are not laid out so."""
  try:
    layers = policy_params["params"]
    n = len(layers)
    kernels = [layers[f"hidden_{i}"]["kernel"] for i in range(n)]
  except (KeyError, TypeError, IndexError):
    return None
  return [int(k.shape[-1]) for k in kernels[:-1]]


def _read_params(path: str | Path) -> Any:
  """The params of a Brax-saved policy file (Brax's `model.load_params`: a pickle)."""
  from brax.io import model

  try:
    params = model.load_params(str(path))
  except Exception as e:  # noqa: BLE001 - any unpickling failure means the same thing here
    raise ValueError(f"{path}: not a Brax-saved params file ({type(e).__name__}: {e})") from None
  if not isinstance(params, (tuple, list)) or len(params) < 2:
    raise ValueError(
      f"{path}: expected the (normalizer, policy[, value]) params Brax's PPO/SAC train returns"
    )
  return tuple(params)


def brax_network(config: BraxPolicyConfig, spec: EnvSpec):
  """The Brax PPO or SAC networks of `config` for an env of `spec`'s sizes."""
  from brax.training import networks as brax_networks
  from brax.training.acme import running_statistics

  kwargs = dict(config.network_factory_kwargs)
  if isinstance(kwargs.get("activation"), str):
    if kwargs["activation"] not in brax_networks.ACTIVATION:
      raise ValueError(
        f"unknown activation {kwargs['activation']!r}; activations: "
        + ", ".join(sorted(brax_networks.ACTIVATION))
      )
    kwargs["activation"] = brax_networks.ACTIVATION[kwargs["activation"]]
  for key in [k for k in kwargs if k.endswith("kernel_init_fn")]:
    if kwargs[key] is None:
      del kwargs[key]
    elif isinstance(kwargs[key], str):
      kwargs[key] = brax_networks.KERNEL_INITIALIZER[kwargs[key]]
  for key in [k for k in kwargs if k.endswith("layer_sizes")]:
    kwargs[key] = tuple(kwargs[key])
  normalize = running_statistics.normalize if config.normalize_observations else (lambda x, y: x)
  factory = network_factory(config.algo)[0]
  return factory(spec.obs_size, spec.action_size, preprocess_observations_fn=normalize, **kwargs)


def _registered_spec(
  config: BraxPolicyConfig, expect_spec: EnvSpec | None, path: str | Path
) -> EnvSpec:
  """The spec of the env a Brax-saved policy acts in (its registered options), checked against
  `expect_spec`."""
  import envs

  spec = envs.spec(config.env)
  problems = [] if expect_spec is None else spec.compatible_with(expect_spec)
  if problems:
    raise ValueError(
      f"the Brax-saved policy {path} acts in {spec.name}, not usable on {expect_spec.name}: "
      + "; ".join(problems)
    )
  return spec


def load_brax_params(path: str | Path, config: BraxPolicyConfig, spec: EnvSpec) -> Any:
  """The params of a Brax-saved policy, checked against the network `config` builds for `spec`
  (observation size, layer shapes): a ValueError saying what does not fit, not a shape error deep
  inside the first call."""
  params = _read_params(path)
  normalizer, policy = params[0], params[1]
  mean = getattr(normalizer, "mean", None)
  if mean is None or tuple(jnp.shape(mean)) != (spec.obs_size,):
    got = "no normalizer params" if mean is None else f"normalizer for {jnp.shape(mean)}"
    raise ValueError(
      f"{path}: {got}, but {spec.name} observes {spec.obs_size} numbers (params[0] must be "
      "Brax's running-statistics state, as PPO/SAC train returns it)"
    )
  network = brax_network(config, spec)
  expected = jax.eval_shape(network.policy_network.init, jax.random.PRNGKey(0))
  shapes = lambda tree: jax.tree.map(lambda x: tuple(jnp.shape(x)), tree)  # noqa: E731
  try:
    fits = shapes(policy) == shapes(expected)
  except (TypeError, ValueError):
    fits = False
  if not fits:
    raise ValueError(
      f"{path}: the policy params do not fit the {config.algo} network "
      f"{json.dumps(storage.jsonable(config.network_factory_kwargs))} for {spec.name} "
      f"({spec.obs_size} observations, {spec.action_size} actions); give its sizes and options "
      f"with --policy-network (e.g. hidden=64x64) or in {sidecar_path(path)}"
    )
  return params


def save_brax_policy(path: str | Path, params: Any, config: BraxPolicyConfig) -> Path:
  """Writes `params` as Brax does (`brax.io.model.save_params`) with the full sidecar beside it:
  a policy `load_policy(path)` reads with no other options."""
  from brax.io import model

  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  model.save_params(str(path), jax.device_get(params))
  storage.write_json(sidecar_path(path), config.to_dict())
  return path


def policy_network_config(path: str | Path, step: int | str | None = None) -> BraxPolicyConfig:
  """The `BraxPolicyConfig` of any `--policy`: a Brax-saved policy's (resolved), a corrected
  policy's base, or a run's (its env, algo and the network config of checkpoint `step`)."""
  fmt = policy_format(path)
  if fmt == "brax":
    return brax_policy_config(path)
  if fmt == "corrected":
    return BraxPolicyConfig.from_dict(read_meta(path)["policy"]["network"])
  run_dir = Path(path)
  spec = run_spec(run_dir)
  algo = storage.read_json(run_dir / "config.json")["train"]["algo"]
  ckpt = run_dir / "checkpoints" / f"{resolve_step(run_dir, step):012d}"
  cfg = json.loads((ckpt / f"{algo}_network_config.json").read_text())
  return BraxPolicyConfig(
    env=spec.name,
    algo=algo,
    normalize_observations=bool(cfg["normalize_observations"]),
    network_factory_kwargs=dict(cfg["network_factory_kwargs"]),
  )


def network_with_defaults(
  path: str | Path, network: Mapping[str, Any] | str | None = None, **defaults: Any
) -> dict[str, Any]:
  """`network` as fields, with `defaults` (e.g. a command's --env) for the fields that neither it
  nor the sidecar of the Brax-saved policy `path` sets; `network` alone for a run directory."""
  fields = parse_policy_network(network)
  if policy_format(path) != "brax":
    return fields
  known = brax_policy_fields(path, fields)
  return {**{k: v for k, v in defaults.items() if v is not None and k not in known}, **fields}


def policy_env_algo(path: str | Path, network: Mapping[str, Any] | str | None = None):
  """(env, algo) of a `--policy` as far as it says: a run's run.json, or a Brax-saved policy's
  sidecar and `network` (None where they do not say)."""
  if policy_format(path) == "brax":
    fields = brax_policy_fields(path, network)
    return fields.get("env"), fields.get("algo")
  run_json = Path(path) / "run.json"
  run = storage.read_json(run_json) if run_json.is_file() else {}
  return run.get("env"), run.get("algo")


# --- corrected policies (`export.export_corrected`) ------------------------------------------------

CORRECTED_ARTIFACT = "corrected_policy.npz"
CORRECTED_FORMAT = "c2net-corrected-policy/1"


def artifact_path(path: str | Path) -> Path:
  """The .npz of a corrected policy given as the file or its export directory."""
  path = Path(path)
  return path / CORRECTED_ARTIFACT if path.is_dir() else path


def is_corrected(path: str | Path) -> bool:
  """Whether `path` is a corrected policy (`export_corrected`'s directory or its .npz)."""
  path = Path(path)
  return (path / CORRECTED_ARTIFACT).is_file() if path.is_dir() else path.suffix == ".npz"


def read_meta(path: str | Path) -> dict[str, Any]:
  """The description a corrected policy file holds (its network, correction, spec, provenance)."""
  file = artifact_path(path)
  try:
    with np.load(file, allow_pickle=False) as z:
      meta = json.loads(str(z["meta"]))
  except (OSError, KeyError, ValueError) as e:
    raise ValueError(f"{file}: not a corrected policy file ({type(e).__name__}: {e})") from None
  if meta.get("format") != CORRECTED_FORMAT:
    raise ValueError(f"{file}: format {meta.get('format')!r}, expected {CORRECTED_FORMAT!r}")
  return meta


def load_corrected(
  path: str | Path, expect_spec: EnvSpec | None = None
) -> tuple[PolicyFn, Any, EnvSpec]:
  """(policy_fn, params, spec) of a corrected policy file (or its export directory):
  `policy_fn(params, obs, key)` is pure and jittable and acts as the corrected arm it was exported
  from. Needs neither the pipeline run nor the env; `expect_spec`, if given, must match its env."""
  from brax.training.acme import running_statistics, specs

  file = artifact_path(path)
  meta = read_meta(file)
  spec = EnvSpec.from_dict(meta["spec"])
  problems = [] if expect_spec is None else spec.compatible_with(expect_spec)
  if problems:
    raise ValueError(
      f"the corrected policy {file} acts in {spec.name}, not usable on {expect_spec.name}: "
      + "; ".join(problems)
    )
  config = BraxPolicyConfig.from_dict(meta["policy"]["network"])
  network = brax_network(config, spec)
  templates = (
    running_statistics.init_state(specs.Array((spec.obs_size,), jnp.dtype("float32"))),
    jax.eval_shape(network.policy_network.init, jax.random.PRNGKey(0)),
  )
  params = []
  with np.load(file, allow_pickle=False) as z:
    W = np.asarray(z["W"])
    for name, template in zip(("normalizer", "policy"), templates):
      leaves, treedef = jax.tree.flatten(template)
      saved = [z[f"{name}/{i}"] for i in range(len(leaves)) if f"{name}/{i}" in z]
      if len(saved) != len(leaves) or any(
        np.shape(s) != np.shape(t) for s, t in zip(saved, leaves)
      ):
        raise ValueError(f"{file}: its {name} params do not fit its network {config.to_dict()}")
      params.append(jax.tree.unflatten(treedef, [jnp.asarray(s) for s in saved]))
  mode = meta["policy"]["policy_mode"]
  base = _policy_fn(network_factory(config.algo)[1](network), mode)
  correction = correct_lib.CorrectionConfig(**meta["correction"])
  fn = correct_lib.correct_policy_fn(base, spec, correction)
  return fn, correct_lib.corrected_params(tuple(params), W, spec, correction), spec
