"""Stage `correct`: the C2-Net action correction, a pure function applied inside the jitted rollout.

Reading of the paper's formula. For action dimension i of d, with causal weight c_i of that action
on the chosen reward variable(s):

    w = softmax(c / tau)
    a'_i = clip(a_i * ((1 - lambda) + lambda * d * w_i), low, high)

`lambda` interpolates between the policy (lambda = 0) and a fully causally re-weighted action
(lambda = 1); `d * w_i` is the gain relative to the uniform weight 1/d, so uniform weights (or any c
with all entries equal) leave the action unchanged for every lambda and the mean gain over the
dimensions is always exactly 1 (the 1/d de-centring). The gain is a magnitude scale: it preserves
the sign the policy chose. `tau` sets how peaked the re-weighting is (tau -> inf: uniform).

A named variant, `additive`, adds instead of scales: a'_i = clip(a_i + lambda * (d * w_i - 1) * scale,
...), a compensation that does not vanish when the policy outputs 0; it has the same identities
(lambda = 0 and uniform weights leave the action unchanged).

Weighting. The paper's reading ("effect") uses c = W @ m, the signed effect of raising each action
on the selected reward. Because the gain scales magnitudes, a dimension the policy currently drives
*against* its effect (a_i < 0 while raising a_i helps) would be amplified in the wrong direction. The
named option "aligned" uses c_i = sign(a_i) * (W @ m)_i instead, so a dimension is up-weighted only
when the policy's current direction helps. "gain" uses c_i = a_i * (W @ m)_i, the derivative of the
predicted return with respect to the log-gain of dimension i at the current action (a_i dR/da_i): the
first-order change of the predicted return under the correction, sum_i (g_i - 1) c_i =
lambda * d * (E_w[c] - mean(c)), is >= 0 by construction, since the softmax weights favour larger c.
All three are offered; the sweeps say which helps.

Causal weights come from the NCM as W[action, reward_component]; `reward_mix` turns the user's
reward selection into the vector m so that c = W @ m.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.spec import EnvSpec

MODES = ("none", "precomputed", "state")
WEIGHTINGS = ("effect", "aligned", "gain")
VARIANTS = ("gain", "additive")


@dataclasses.dataclass(frozen=True)
class CorrectionConfig:
  """How to correct. `reward` is "total", one component name, or {component: weight}."""

  mode: str = "precomputed"
  lam: float = 0.5
  tau: float = 1.0
  reward: str | Mapping[str, float] = "total"
  variant: str = "gain"
  weighting: str = "effect"
  additive_scale: float = 0.1

  def __post_init__(self):
    if self.weighting not in WEIGHTINGS:
      raise ValueError(f"unknown weighting {self.weighting!r}; weightings: {', '.join(WEIGHTINGS)}")
    if self.mode not in MODES:
      raise ValueError(f"unknown correction mode {self.mode!r}; modes: {', '.join(MODES)}")
    if self.variant not in VARIANTS:
      raise ValueError(
        f"unknown correction variant {self.variant!r}; variants: {', '.join(VARIANTS)}"
      )
    if not 0.0 <= self.lam <= 1.0:
      raise ValueError(f"lambda must be in [0, 1], got {self.lam}")
    if not self.tau > 0.0:
      raise ValueError(f"tau must be > 0, got {self.tau}")


def reward_mix(
  spec_or_names: EnvSpec | Sequence[str], reward: str | Mapping[str, float] = "total"
) -> np.ndarray:
  """The mixing vector m over reward components for a reward selection."""
  names = tuple(spec_or_names.reward_names if isinstance(spec_or_names, EnvSpec) else spec_or_names)
  if isinstance(reward, str):
    if reward == "total":
      return np.ones(len(names), np.float32)
    reward = {reward: 1.0}
  unknown = sorted(set(reward) - set(names))
  if unknown:
    raise ValueError(
      f"unknown reward component(s) {unknown}; components: {', '.join(names)} (or 'total')"
    )
  return np.asarray([float(reward.get(n, 0.0)) for n in names], np.float32)


def action_gains(c: jax.Array, lam: jax.Array | float, tau: jax.Array | float) -> jax.Array:
  """Per-dimension gains (1 - lambda) + lambda * d * softmax(c / tau); their mean is exactly 1."""
  d = c.shape[-1]
  w = jax.nn.softmax(c / tau, axis=-1)
  return (1.0 - lam) + lam * d * w


def correct_action(
  action: jax.Array,
  c: jax.Array,
  lam: jax.Array | float,
  tau: jax.Array | float,
  low: float = -1.0,
  high: float = 1.0,
  variant: str = "gain",
  additive_scale: float = 0.1,
) -> jax.Array:
  """The corrected action (see the module docstring); pure and jittable, broadcasting over batch axes."""
  gains = action_gains(c, lam, tau)
  if variant == "gain":
    corrected = action * gains
  elif variant == "additive":
    corrected = action + (gains - 1.0) * additive_scale
  else:
    raise ValueError(f"unknown correction variant {variant!r}; variants: {', '.join(VARIANTS)}")
  return jnp.clip(corrected, low, high)


def entropy_change(gains: jax.Array) -> jax.Array:
  """Change of the policy's differential entropy implied by scaling action dims by `gains`.

  Scaling a continuous action density by a diagonal gain G changes its entropy by log|det G| =
  sum_i log g_i (before clipping to the bounds). This is the policy-entropy metric reported.
  """
  return jnp.sum(jnp.log(jnp.maximum(gains, 1e-12)), axis=-1)


def causal_weight_vector(
  W: jax.Array, mix: jax.Array, action: jax.Array | None = None, weighting: str = "effect"
) -> jax.Array:
  """Each action's causal weight on the selected reward: W @ m ("effect"), sign(a) * W @ m ("aligned")
  or a * W @ m ("gain")."""
  return orient_weight_vector(W @ mix, action, weighting)


def orient_weight_vector(
  c: jax.Array, action: jax.Array | None = None, weighting: str = "effect"
) -> jax.Array:
  """Applies the weighting to c = W @ m: unchanged ("effect"), sign-aligned with the action ("aligned")
  or times the action ("gain", a_i dR/da_i)."""
  if weighting in ("aligned", "gain") and action is None:
    raise ValueError(f"the {weighting!r} weighting needs the action")
  if weighting == "aligned":
    c = jnp.where(action < 0, -c, c)
  elif weighting == "gain":
    c = action * c
  elif weighting != "effect":
    raise ValueError(f"unknown weighting {weighting!r}; weightings: {', '.join(WEIGHTINGS)}")
  return c


def describe(config: CorrectionConfig) -> dict[str, Any]:
  return dataclasses.asdict(config)


# --- a corrected policy as one function ---------------------------------------------------------


def correct_policy_fn(policy_fn: Callable, spec, correction: CorrectionConfig) -> Callable:
  """`policy_fn` corrected with `correction`'s reward, weighting and variant (mode "precomputed"):
  pure and jittable, for one observation or a batch. Its params are `corrected_params(...)`: the
  base policy's params, W, lambda and tau, which enter as arrays (as in the paired rollout, whose
  corrected arms they reproduce on the same states to the bit; changing them needs no recompile).
  Keeps `policy_fn.policy_mode` when it has one."""
  if correction.mode != "precomputed":
    raise ValueError(
      f"a corrected policy function takes mode 'precomputed' (one W), got {correction.mode!r}"
    )
  mix = jnp.asarray(reward_mix(spec, correction.reward))
  c = correction
  low, high = spec.action_low, spec.action_high

  def corrected(params, obs, key):
    raw = policy_fn(params["policy"], obs, key)
    weights = orient_weight_vector(params["W"] @ mix, raw, c.weighting)
    return correct_action(
      raw, weights, params["lam"], params["tau"], low, high, c.variant, c.additive_scale
    )

  if hasattr(policy_fn, "policy_mode"):
    corrected.policy_mode = policy_fn.policy_mode  # type: ignore[attr-defined]
  return corrected


def corrected_params(
  policy_params: Any, W: Any, spec, correction: CorrectionConfig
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


def correction_config(ev: Any, lam: float, tau: float) -> CorrectionConfig:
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
