"""A correction fitted to any policy, in memory: `fit_correction(env, policy_fn, params)` runs the
pipeline's collect -> discover -> fit -> sweep on any registered env (no run directory, nothing
resumed) and returns the chosen `CorrectedPolicy`, a pure policy function (`correct.correct_policy_fn`)
with its params (the base policy's, W, lambda and tau), and the sweep's result.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import numpy as np

from c2net_jax.evaluate import correct as correct_lib
from c2net_jax.evaluate.correct import CorrectionConfig
from c2net_jax.training.policy import PolicyFn
from envs.spec import EnvSpec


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
  from c2net_jax.evaluate.rollout import rollout_for
  from c2net_jax.ncm import fit_ncm
  from c2net_jax.pipeline.config import PipelineConfig
  from c2net_jax.evaluate.sweep import sweep_and_select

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
  correction = correct_lib.correction_config(
    c.eval, result["chosen"]["lam"], result["chosen"]["tau"]
  )
  policy = CorrectedPolicy(
    correct_lib.correct_policy_fn(policy_fn, spec, correction),
    correct_lib.corrected_params(params, W, spec, correction),
    spec,
    correction,
  )
  return policy, result
