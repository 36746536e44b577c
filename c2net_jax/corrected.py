"""A corrected policy as one function and one file: any policy, its causal weights W, lambda and tau.

`correct_policy_fn(policy_fn, spec, correction)` wraps any pure `policy_fn(params, obs, key)` in
the correction that the paired rollout applies to its corrected arms in mode "precomputed"
(`evaluate.make_paired_rollout`): a' = clip(a * ((1 - lambda) + lambda * d * softmax(c / tau))),
c the weighting of W @ m (`correct`); its params (`corrected_params`) are the base policy's, W,
lambda and tau. The same states give the same actions as the sweep's arm of that (lambda, tau).

`fit_correction(env, policy_fn, params)` finds W and (lambda, tau) for any such policy on any
registered env: the pipeline's collect -> discover -> fit -> sweep, in memory (no run directory,
nothing resumed), returning the chosen `CorrectedPolicy` and the sweep's result.

`export_corrected(run, out)` writes a finished pipeline run's corrected policy (its chosen (lambda,
tau), or one given) as `OUT/corrected_policy.npz`: the base policy's inference params (Brax's
normalizer and policy params, as leaves), its network (`policy.BraxPolicyConfig`), W, the correction
and the env's spec, with `OUT/corrected.json`, the same description for people. No pickle: the file
loads with `allow_pickle=False`. `load_corrected(path)` gives (policy_fn, params, spec) as
`policy.load_policy` does (params: `corrected_params`), and so does `load_policy(path)` itself:
every command's `--policy` takes it. Mode "state" (weights that follow the state through the NCM) is not exported.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax import correct as correct_lib
from c2net_jax import storage
from c2net_jax.correct import CorrectionConfig
from c2net_jax.training.policy import PolicyFn
from envs.spec import EnvSpec

ARTIFACT = "corrected_policy.npz"
DESCRIPTION = "corrected.json"
FORMAT = "c2net-corrected-policy/1"


def correct_policy_fn(policy_fn: PolicyFn, spec: EnvSpec, correction: CorrectionConfig) -> PolicyFn:
  """`policy_fn` corrected with `correction`'s reward, weighting and variant (mode "precomputed"):
  pure and jittable, for one observation or a batch. Its params are `corrected_params(...)`: the
  base policy's params, W, lambda and tau, which enter as arrays (as in the paired rollout, whose
  corrected arms they reproduce on the same states to the bit; changing them needs no recompile).
  Keeps `policy_fn.policy_mode` when it has one."""
  if correction.mode != "precomputed":
    raise ValueError(
      f"a corrected policy function takes mode 'precomputed' (one W), got {correction.mode!r}"
    )
  mix = jnp.asarray(correct_lib.reward_mix(spec, correction.reward))
  c = correction
  low, high = spec.action_low, spec.action_high

  def corrected(params, obs, key):
    raw = policy_fn(params["policy"], obs, key)
    weights = correct_lib.orient_weight_vector(params["W"] @ mix, raw, c.weighting)
    return correct_lib.correct_action(
      raw, weights, params["lam"], params["tau"], low, high, c.variant, c.additive_scale
    )

  if hasattr(policy_fn, "policy_mode"):
    corrected.policy_mode = policy_fn.policy_mode  # type: ignore[attr-defined]
  return corrected


def corrected_params(
  policy_params: Any, W: Any, spec: EnvSpec, correction: CorrectionConfig
) -> dict[str, Any]:
  """The params of `correct_policy_fn`'s function: {"policy", "W" [actions, rewards], "lam", "tau"}
  (float32, as the paired rollout computes with them)."""
  W = jnp.asarray(W, jnp.float32)
  if W.shape != (spec.action_size, spec.num_rewards):
    raise ValueError(
      f"W has shape {tuple(W.shape)}; {spec.name} needs [actions, rewards] = "
      f"{(spec.action_size, spec.num_rewards)}"
    )
  return {
    "policy": policy_params,
    "W": W,
    "lam": jnp.float32(correction.lam),
    "tau": jnp.float32(correction.tau),
  }


@dataclasses.dataclass(frozen=True)
class CorrectedPolicy:
  """A corrected policy: `policy_fn(params, obs, key)` is the base policy corrected with
  `correction`; `params` holds the base policy's params, W, lambda and tau (`corrected_params`);
  `act(obs, key)` applies it to them."""

  policy_fn: PolicyFn
  params: Any
  spec: EnvSpec
  correction: CorrectionConfig

  @property
  def W(self) -> np.ndarray:
    return np.asarray(self.params["W"])

  def act(self, obs: jax.Array, key: jax.Array) -> jax.Array:
    return self.policy_fn(self.params, obs, key)


def fit_correction(
  env,
  policy_fn: PolicyFn,
  params: Any,
  config=None,
  progress_fn: Callable[[str, str, dict[str, Any]], None] | None = None,
) -> tuple[CorrectedPolicy, dict[str, Any]]:
  """W and (lambda, tau) for `policy_fn(params, obs, key)` on `env` (any registered env).

  The pipeline's stages after training, in memory: transitions of the policy (plus the collect
  config's exploration noise), the causal graph, the NCM, and the lambda x tau sweep that chooses
  on validation seeds and reports on held-out seeds (mode "precomputed"). `config`: a
  `PipelineConfig` (default: the smoke preset for the env); its train and policy fields are unused.
  `progress_fn(stage, event, info)` hears each stage's "start" and "done".

  Returns (the chosen `CorrectedPolicy`, the sweep's result as `sweep.sweep_and_select` gives it):
  lambda = 0 (the policy itself) when no setting beat it on the validation seeds.
  """
  from c2net_jax.collect import collect_transitions
  from c2net_jax.discover import discover_graph
  from c2net_jax.evaluate import rollout_for
  from c2net_jax.ncm import fit_ncm
  from c2net_jax.pipeline import PipelineConfig
  from c2net_jax.sweep import sweep_and_select

  spec = env.spec
  c = config if config is not None else PipelineConfig.for_preset(spec.name)
  if c.eval.mode != "precomputed":
    raise ValueError(f"fit_correction sweeps mode 'precomputed', not {c.eval.mode!r}")
  emit = progress_fn or (lambda *a: None)

  def stage(name, fn):
    emit(name, "start", {})
    out = fn()
    emit(name, "done", {})
    return out

  data = stage(
    "collect",
    lambda: collect_transitions(env, lambda obs, key: policy_fn(params, obs, key), c.collect),
  )
  graph = stage("discover", lambda: discover_graph(data, c.discover))
  fitted = stage("fit", lambda: fit_ncm(data, graph, c.ncm, seeds=c.ncm_seeds))
  W = np.asarray(fitted.precomputed_weights, np.float32)
  rollout = rollout_for(env, policy_fn, spec, c.eval)
  result = stage("sweep", lambda: sweep_and_select(rollout, spec, params, W, None, c.sweep))
  correction = _correction(c.eval, result["chosen"]["lam"], result["chosen"]["tau"])
  policy = CorrectedPolicy(
    correct_policy_fn(policy_fn, spec, correction),
    corrected_params(params, W, spec, correction),
    spec,
    correction,
  )
  return policy, result


def _correction(ev: Any, lam: float, tau: float) -> CorrectionConfig:
  """The `CorrectionConfig` of (lam, tau) under an `EvalConfig` (or its dict in a summary.json)."""
  get = ev.get if isinstance(ev, dict) else lambda k, d=None: getattr(ev, k, d)
  reward = get("reward", "total")
  return CorrectionConfig(
    mode="precomputed",
    lam=float(lam),
    tau=float(tau),
    reward=reward if isinstance(reward, str) else dict(reward),
    variant=get("variant", "gain"),
    weighting=get("weighting", "effect"),
    additive_scale=float(get("additive_scale", 0.1)),
  )


# --- the artifact ----------------------------------------------------------------------------------


def save_corrected(
  path: str | Path,
  params: Any,
  network,
  W: Any,
  correction: CorrectionConfig,
  spec: EnvSpec,
  policy_mode: str = "deterministic",
  extra: dict[str, Any] | None = None,
) -> Path:
  """Writes a corrected policy as one .npz (see the module docstring): `params` are a Brax PPO/SAC
  policy's (normalizer, policy[, ...]) params, of which the first two (all inference needs) are
  kept; `network` its `policy.BraxPolicyConfig`."""
  from c2net_jax import identity

  normalizer, policy = jax.device_get(params[0]), jax.device_get(params[1])
  meta = {
    "format": FORMAT,
    "policy": {"network": network.to_dict(), "policy_mode": policy_mode},
    "correction": dataclasses.asdict(correction),
    "spec": spec.to_dict(),
    **identity.of_spec(spec),
    "packages": storage.package_versions(),
    **(extra or {}),
  }
  arrays = {"W": np.asarray(W, np.float32)}
  for name, tree in (("normalizer", normalizer), ("policy", policy)):
    for i, leaf in enumerate(jax.tree.leaves(tree)):
      arrays[f"{name}/{i}"] = np.asarray(leaf)
  arrays["meta"] = np.asarray(json.dumps(storage.jsonable(meta)))
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  import io

  buf = io.BytesIO()
  np.savez(buf, **arrays)
  storage.atomic_write_bytes(path, buf.getvalue())
  return path


def artifact_path(path: str | Path) -> Path:
  """The .npz of a corrected policy given as the file or its export directory."""
  path = Path(path)
  return path / ARTIFACT if path.is_dir() else path


def is_corrected(path: str | Path) -> bool:
  """Whether `path` is a corrected policy (`export_corrected`'s directory or its .npz)."""
  path = Path(path)
  return (path / ARTIFACT).is_file() if path.is_dir() else path.suffix == ".npz"


def read_meta(path: str | Path) -> dict[str, Any]:
  """The description a corrected policy file holds (its network, correction, spec, provenance)."""
  file = artifact_path(path)
  try:
    with np.load(file, allow_pickle=False) as z:
      meta = json.loads(str(z["meta"]))
  except (OSError, KeyError, ValueError) as e:
    raise ValueError(f"{file}: not a corrected policy file ({type(e).__name__}: {e})") from None
  if meta.get("format") != FORMAT:
    raise ValueError(f"{file}: format {meta.get('format')!r}, expected {FORMAT!r}")
  return meta


def load_corrected(
  path: str | Path, expect_spec: EnvSpec | None = None
) -> tuple[PolicyFn, Any, EnvSpec]:
  """(policy_fn, params, spec) of a corrected policy file (or its export directory):
  `policy_fn(params, obs, key)` is pure and jittable and acts as the corrected arm it was exported
  from. Needs neither the pipeline run nor the env; `expect_spec`, if given, must match its env."""
  from brax.training.acme import running_statistics, specs

  from c2net_jax.training import policy as policy_lib

  file = artifact_path(path)
  meta = read_meta(file)
  spec = EnvSpec.from_dict(meta["spec"])
  problems = [] if expect_spec is None else spec.compatible_with(expect_spec)
  if problems:
    raise ValueError(
      f"the corrected policy {file} acts in {spec.name}, not usable on {expect_spec.name}: "
      + "; ".join(problems)
    )
  config = policy_lib.BraxPolicyConfig.from_dict(meta["policy"]["network"])
  network = policy_lib.brax_network(config, spec)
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
  base = policy_lib._policy_fn(policy_lib.network_factory(config.algo)[1](network), mode)
  correction = CorrectionConfig(**meta["correction"])
  fn = correct_policy_fn(base, spec, correction)
  return fn, corrected_params(tuple(params), W, spec, correction), spec


def export_corrected(
  run_dir: str | Path, out: str | Path, lam: float | None = None, tau: float | None = None
) -> Path:
  """Writes the corrected policy of a finished pipeline run (mode "precomputed") into `out`:
  `corrected_policy.npz` and `corrected.json` (see the module docstring). (lam, tau): the run's
  chosen setting (summary.json `chosen`) unless both are given. Returns the .npz's path."""
  import envs
  from c2net_jax import identity
  from c2net_jax.training import policy as policy_lib
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.pipeline import RunDir

  if (lam is None) != (tau is None):
    raise ValueError("give both --lambda and --tau, or neither (the run's chosen setting)")
  out = Path(out)
  if out.exists() and (not out.is_dir() or any(out.iterdir())):
    raise FileExistsError(f"--out {out} already exists; choose a new directory")
  run = RunDir(run_dir)
  summary = run.summary()
  ev = summary["config"]["eval"]
  if ev["mode"] != "precomputed":
    raise ValueError(
      f"{run_dir} corrects in mode {ev['mode']!r}; a corrected policy is exported for mode "
      "precomputed (one W) only"
    )
  chosen = summary["chosen"]
  lam, tau = (chosen["lam"], chosen["tau"]) if lam is None else (lam, tau)
  correction = _correction(ev, lam, tau)
  spec = envs.spec(summary["config"]["env"])
  fitted = FittedNCM.load(run.ncm())
  identity.check(str(run.ncm()), fitted.identity, f"the run {run.root}", identity.of_spec(spec))
  policy_path = run.policy()
  policy_mode = summary.get("policy_mode", "deterministic")
  _, params, _ = policy_lib.load_policy(policy_path, expect_spec=spec, policy_mode=policy_mode)
  network = policy_lib.policy_network_config(policy_path)
  arm = summary.get("heldout_arm", {})
  same_arm = (float(arm.get("lam", -1)), float(arm.get("tau", -1))) == (
    correction.lam,
    correction.tau,
  )
  extra = {
    "source": {
      "run": str(run_dir),
      "policy": str(policy_path),
      "stage_keys": summary.get("stage_keys"),
      "chosen": chosen,
      "setting": "chosen"
      if (correction.lam, correction.tau) == (chosen["lam"], chosen["tau"])
      else "given",
      **({"heldout_return": summary["heldout"]["return"]} if same_arm else {}),
    }
  }
  path = save_corrected(
    out / ARTIFACT,
    params,
    network,
    fitted.precomputed_weights,
    correction,
    spec,
    policy_mode,
    extra,
  )
  meta = read_meta(path)
  meta.pop("packages", None)
  storage.write_json(out / DESCRIPTION, {**meta, "W": np.asarray(fitted.precomputed_weights)})
  return path
