"""Stage `evaluate`: corrected and uncorrected policies side by side in one jitted, paired rollout.

`make_paired_rollout` builds one compiled function: `lax.scan` over time of
(policy -> correction -> env.step), `vmap`ped over envs and over K correction settings ("arms", each a
(lambda, tau) pair). Every arm starts from the same initial states and uses the same per-step policy
keys, so arms differ only by the correction (a paired design; with a stochastic policy, see
`EvalConfig.policy_mode`, every arm draws the same sampling noise). Each env plays one episode of up to
`num_steps` steps; after a termination (a fall) its rewards are masked. Per-episode returns by
component, fall flags and times, short-window returns, action statistics and per-step mean curves
are reduced on the device; nothing crosses to the host inside the rollout. Given a causal model's
linear SCM (`state_model`), its state-prediction error along each arm's own trajectories is reduced too.

A sweep over lambda x tau is the same call with more arms: one compilation for the whole grid.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from c2net_jax.evaluate import correct as correct_lib
from c2net_jax import distributed, storage
from c2net_jax import mesh as mesh_lib
from c2net_jax.evaluate import stats
from c2net_jax.ncm.evaluation import LinearSCM
from c2net_jax.training.policy import PolicyFn, check_policy_mode
from envs.base import reward_components
from envs.spec import EnvSpec

WeightsFn = Callable[[Any, jax.Array], jax.Array]  # (ncm_params, obs) -> W [action, reward]


@dataclasses.dataclass(frozen=True)
class EvalConfig:
  """Rollout settings shared by evaluate and sweep.

  `policy_mode` names the policy the rollout is given (`policy.load_policy(..., policy_mode=...)`):
  "deterministic" (the mode of Brax's policy distribution; the default) or "stochastic" (actions
  sampled from it, as in Brax's training evaluation). It is recorded with the results, and
  `make_paired_rollout` refuses a `policy_fn` whose own `policy_mode` says otherwise.

  `state_refresh` (mode "state" only): the NCM's weights W(s) @ m are recomputed every that many
  steps and held in between (1, the default, is the paper's per-step weighting). The held vector is
  still oriented by the current action under the "aligned" and "gain" weightings. A refresh of k divides the
  NCM's per-step cost by k, for weights that lag the state by up to k - 1 steps.
  """

  num_envs: int = 64
  num_steps: int | None = None  # None: the env spec's episode length
  windows: tuple[int, ...] = (300, 500)
  seed: int = 0
  mode: str = "precomputed"
  reward: Any = "total"
  weighting: str = "effect"
  variant: str = "gain"
  additive_scale: float = 0.1
  policy_mode: str = "deterministic"
  state_refresh: int = 1

  def __post_init__(self):
    if (
      isinstance(self.num_envs, bool)
      or not isinstance(self.num_envs, (int, np.integer))
      or self.num_envs < 2
    ):
      raise ValueError(
        f"evaluate needs num_envs >= 2 (statistics need at least two episodes), got {self.num_envs!r}"
      )
    if self.num_steps is not None and (
      isinstance(self.num_steps, bool)
      or not isinstance(self.num_steps, (int, np.integer))
      or self.num_steps < 1
    ):
      raise ValueError(
        f"evaluate needs num_steps >= 1 (or None: the env's episode length), got {self.num_steps!r}"
      )
    check_options(
      mode=self.mode,
      weighting=self.weighting,
      variant=self.variant,
      policy_mode=self.policy_mode,
      state_refresh=self.state_refresh,
    )


def check_options(
  *,
  mode: str,
  weighting: str,
  variant: str = "gain",
  policy_mode: str = "deterministic",
  state_refresh: int = 1,
) -> None:
  """ValueError naming the valid choices for a bad rollout option (also used before a pipeline trains)."""
  check_policy_mode(policy_mode)
  if state_refresh < 1:
    raise ValueError(f"state_refresh must be >= 1, got {state_refresh}")
  if mode not in correct_lib.MODES:
    raise ValueError(f"unknown correction mode {mode!r}; modes: {', '.join(correct_lib.MODES)}")
  if weighting not in correct_lib.WEIGHTINGS:
    raise ValueError(
      f"unknown weighting {weighting!r}; weightings: {', '.join(correct_lib.WEIGHTINGS)}"
    )
  if variant not in correct_lib.VARIANTS:
    raise ValueError(f"unknown variant {variant!r}; variants: {', '.join(correct_lib.VARIANTS)}")


def make_paired_rollout(
  env,
  policy_fn: PolicyFn,
  spec: EnvSpec,
  config: EvalConfig,
  weights_fn: WeightsFn | None = None,
  weight_vector_fn: Callable[..., jax.Array] | None = None,
  batch_weight_vector_fn: Callable[..., jax.Array] | None = None,
  state_model: LinearSCM | None = None,
  mesh: Mesh | None = None,
  env_chunk: int | None = None,
) -> Callable[..., dict[str, jax.Array]]:
  """Returns jitted f(policy_params, W, ncm_params, lams [K], taus [K], key) -> per-arm results.

  `env_chunk` (see `check_env_chunk`): the envs are stepped in sequential chunks of this many
  (None: all at once), for batches that do not fit in device memory at once; every env gets the
  keys it gets unchunked, so the episodes are the same up to float rounding, and only one chunk's
  states are live at a time.

  `mesh` (one axis, `mesh.ENV_AXIS`; see `mesh.env_mesh`): the envs are split over its devices. The computation
  is the same program, partitioned by XLA (every per-env array carries a sharding constraint on its
  env axis, per-step means become cross-device reductions); results stay sharded on their env axis
  until they are read. `num_envs` must divide evenly over the devices.

  `W` [action, reward] is the precomputed weight matrix (used in mode "precomputed"), shared by every
  arm, or [K, action, reward]: one per arm (a control arm's re-weighting beside the causal one); in mode
  "state", `weights_fn(ncm_params, obs)` gives W at every step, or, cheaper and equal,
  `weight_vector_fn(ncm_params, obs, mix)` gives W @ mix directly (one VJP, see
  `ncm.make_weight_vector_fn`), or `batch_weight_vector_fn(ncm_params, obs [N, O], mix)` gives it
  for every arm's and env's state in one call (`ncm.make_batch_weight_vector_fn`; preferred when
  given); in mode "none" no correction code runs at all (the plain policy rollout). `rollout_for`
  picks these from a `FittedNCM`.

  `state_model` (optional): the causal model's state prediction is scored along every arm's own
  trajectories. At each live step its prediction of [s_t+1, r_t] from [s_t, a_t] (a_t the action
  applied) is compared with what the env did; `state_model_sq_error` [K, n_out] is the mean squared
  error per output over every live step of every env (`summarize` turns it into NRMSE). Given the
  linear SCM of the NCM's significant edges (`ncm.evaluation.significant_scm`), this is Table 1's measure on
  the states the (corrected) policy actually visits: how far the correction leads the policy from the
  data the causal model was fitted on.

  Pairing: all arms start from the same reset keys, and at every step env e of every arm calls
  `policy_fn(policy_params, obs, k_e)` with the same key k_e; the correction is then applied to that
  action. With a stochastic policy (`load_policy(..., policy_mode="stochastic")`) every arm thus
  draws the same noise eps (common random numbers): the sampled raw action tanh(mean + std * eps) is
  what gets corrected, arms with lambda = 0 give identical episodes, and corrected arms differ from
  the uncorrected one only through the correction (and the states it leads to), not through other
  samples.
  """
  policy_mode = getattr(policy_fn, "policy_mode", None)
  if policy_mode is not None and policy_mode != config.policy_mode:
    raise ValueError(
      f"policy_fn is {policy_mode} but the EvalConfig says policy_mode={config.policy_mode!r}"
    )
  num_steps = config.num_steps or spec.episode_length
  windows = tuple(w for w in config.windows if w <= num_steps) or (num_steps,)
  mix = jnp.asarray(correct_lib.reward_mix(spec, config.reward))
  if (
    config.mode == "state"
    and weights_fn is None
    and weight_vector_fn is None
    and batch_weight_vector_fn is None
  ):
    raise ValueError(
      "mode 'state' needs the NCM's weights_fn, weight_vector_fn or batch_weight_vector_fn"
    )
  low, high = spec.action_low, spec.action_high
  fwd_index = _forward_index(spec)
  if state_model is not None:
    n_in, n_out = spec.obs_size + spec.action_size, spec.obs_size + spec.num_rewards
    if state_model.coef.shape != (1 + n_in, n_out):
      raise ValueError(
        f"state_model has coefficients {state_model.coef.shape}, the env needs {(1 + n_in, n_out)}"
      )
    coef = jnp.asarray(state_model.coef, jnp.float32)

  refresh = config.state_refresh if config.mode == "state" else 1

  def weight_vector(ncm_params, obs):
    """W(s) @ m, not yet oriented (what a refresh interval holds)."""
    if weight_vector_fn is not None:
      return weight_vector_fn(ncm_params, obs, mix)
    return weights_fn(ncm_params, obs) @ mix

  def all_weight_vectors(ncm_params, obs):
    """W(s) @ m for every arm's and env's state, obs [K, E, O] -> [K, E, A]."""
    if batch_weight_vector_fn is not None:
      flat = batch_weight_vector_fn(ncm_params, obs.reshape((-1, obs.shape[-1])), mix)
      return flat.reshape(obs.shape[:-1] + flat.shape[-1:])
    return jax.vmap(jax.vmap(weight_vector, in_axes=(None, 0)), in_axes=(None, 0))(ncm_params, obs)

  # Mode "state" computes every env's weights before the per-env step (in one call when a batch
  # function is given) on every step, or on refresh steps only; else per env inside that step.
  per_step_batch = config.mode == "state" and refresh == 1 and batch_weight_vector_fn is not None

  def act(policy_params, W, ncm_params, lam, tau, obs, key, held=None):
    raw = policy_fn(policy_params, obs, key)
    if config.mode == "none":
      return raw, raw, jnp.ones_like(raw)
    if (
      held is not None
    ):  # W(s) @ m computed for the whole batch before the step (or held since a refresh)
      vector = held
    else:
      vector = weight_vector(ncm_params, obs) if config.mode == "state" else W @ mix
    c = correct_lib.orient_weight_vector(vector, raw, config.weighting)
    gains = correct_lib.action_gains(c, lam, tau)
    action = correct_lib.correct_action(
      raw, c, lam, tau, low, high, config.variant, config.additive_scale
    )
    return action, raw, gains

  check_env_chunk(env_chunk, config.num_envs)
  total_envs = config.num_envs
  E = env_chunk or total_envs  # envs stepped at once
  mesh_lib.check_split(E, mesh, "envs" if E == total_envs else "envs of a chunk (env_chunk)")
  shard = functools.partial(mesh_lib.shard_axis, mesh)

  def env_slice(keys, offset):
    """This chunk's share of keys split for all envs (all of them when unchunked)."""
    return keys if offset is None else jax.lax.dynamic_slice_in_dim(keys, offset, E)

  def core(policy_params, W, ncm_params, lams, taus, key, offset=None):
    """Envs [offset, offset + E) of the rollout: the final accumulators and the per-step curves
    (means over these envs unchunked, sums when `offset` is given, for combining chunks)."""
    k_reset, k_steps = jax.random.split(key)
    reset_keys = env_slice(jax.random.split(k_reset, total_envs), offset)
    state0 = shard(jax.vmap(env.reset)(shard(reset_keys, 0)), 0)
    K = lams.shape[0]
    W_arms = W if W.ndim == 3 else jnp.broadcast_to(W, (K,) + W.shape)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x[None], (K,) + x.shape), state0)
    R, A = spec.num_rewards, spec.action_size
    zeros = lambda *s: jnp.zeros((K, E) + s)  # noqa: E731
    carry0 = dict(
      state=states,
      alive=jnp.ones((K, E), bool),
      ret=zeros(R),
      win=zeros(len(windows)),
      length=zeros(),
      abs_raw=zeros(A),
      abs_act=zeros(A),
      gain=zeros(A),
      dH=zeros(),
    )
    if refresh > 1:
      carry0["held"] = zeros(A)
    carry0 = shard(carry0, 1)  # [K, E, ...]
    if state_model is not None:
      carry0["model_sq"] = jnp.zeros((K, state_model.coef.shape[1]))

    def step(carry, inputs):
      t, key_t = inputs
      # shared by all arms: paired noise
      env_keys = shard(env_slice(jax.random.split(key_t, total_envs), offset), 0)
      held = None
      if (
        refresh > 1
      ):  # a scalar predicate outside the vmaps: a real branch, the NCM runs only on refresh steps
        held = jax.lax.cond(
          t % refresh == 0,
          lambda: all_weight_vectors(ncm_params, carry["state"].obs),
          lambda: carry["held"],
        )
      elif per_step_batch:
        held = all_weight_vectors(ncm_params, carry["state"].obs)

      def per_env(arm, state, k, held_e):
        lam, tau, w = arm
        action, raw, gains = act(policy_params, w, ncm_params, lam, tau, state.obs, k, held_e)
        return env.step(state, action), action, raw, gains

      per_arm = jax.vmap(per_env, in_axes=(None, 0, 0, 0 if held is not None else None))
      nxt, action, raw, gains = jax.vmap(
        per_arm, in_axes=((0, 0, 0), 0, None, 0 if held is not None else None)
      )((lams, taus, W_arms), carry["state"], env_keys, held)
      alive = carry["alive"]
      live = alive.astype(jnp.float32)
      # Masked with `where`, not a product: a terminated env keeps stepping (no reset) and its
      # physics may diverge to NaN, and NaN * 0 is NaN.
      masked = lambda x: jnp.where(
        alive.reshape(alive.shape + (1,) * (x.ndim - alive.ndim)), x, 0.0
      )  # noqa: E731
      comps = masked(reward_components(nxt))
      total = comps.sum(-1)
      in_win = jnp.asarray([t < w for w in windows], jnp.float32)
      out = dict(
        state=nxt,
        alive=alive & (nxt.done < 0.5),
        ret=carry["ret"] + comps,
        win=carry["win"] + total[..., None] * in_win,
        length=carry["length"] + live,
        abs_raw=carry["abs_raw"] + masked(jnp.abs(raw)),
        abs_act=carry["abs_act"] + masked(jnp.abs(action)),
        gain=carry["gain"] + masked(gains),
        dH=carry["dH"] + masked(correct_lib.entropy_change(gains)),
      )
      if refresh > 1:
        out["held"] = held
      out = shard(out, 1)
      if state_model is not None:
        x = jnp.concatenate([carry["state"].obs, action], axis=-1)
        err = (
          coef[0] + x @ coef[1:] - jnp.concatenate([nxt.obs, comps], axis=-1)
        )  # comps: 0 where masked anyway
        out["model_sq"] = carry["model_sq"] + jnp.sum(masked(err**2), axis=1)
      forward = comps[..., fwd_index] if fwd_index is not None else jnp.zeros((K, E))
      if offset is None:
        curve = dict(
          reward_mean=total.mean(-1),
          reward_std=total.std(-1),
          alive=live.mean(-1),
          forward=forward.mean(-1),
        )
      else:
        curve = dict(
          reward_sum=total.sum(-1),
          reward_sq=(total**2).sum(-1),
          alive=live.sum(-1),
          forward=forward.sum(-1),
        )
      return out, curve

    ts = jnp.arange(num_steps)
    final, curves = jax.lax.scan(step, carry0, (ts, jax.random.split(k_steps, num_steps)))
    final.pop("state")  # the envs' last physics state is not a result
    final.pop("held", None)
    return final, curves

  def finish(final, curves):
    """The results from the accumulators of all envs and the per-step mean curves."""
    n = jnp.maximum(final["length"], 1.0)
    extra = {}
    if state_model is not None:
      extra["state_model_sq_error"] = (
        final["model_sq"] / jnp.maximum(final["length"].sum(-1), 1.0)[:, None]
      )
    return dict(
      **extra,
      returns=final["ret"],
      window_returns=final["win"],
      length=final["length"],
      fell=~final["alive"],
      mean_abs_raw=final["abs_raw"] / n[..., None],
      mean_abs_action=final["abs_act"] / n[..., None],
      mean_gain=final["gain"] / n[..., None],
      entropy_change=final["dH"] / n,
      curve_reward_mean=curves["reward_mean"].T,
      curve_reward_std=curves["reward_std"].T,
      curve_alive=curves["alive"].T,
      curve_forward=jnp.cumsum(curves["forward"], axis=0).T,
    )

  def rollout(policy_params, W, ncm_params, lams, taus, key):
    if E == total_envs:
      return finish(*core(policy_params, W, ncm_params, lams, taus, key))
    chunks = total_envs // E
    finals, sums = jax.lax.map(
      lambda offset: core(policy_params, W, ncm_params, lams, taus, key, offset),
      jnp.arange(chunks) * E,
    )
    # per-env accumulators [chunks, K, E, ...] -> [K, chunks * E, ...], in env order
    final = {
      k: jnp.moveaxis(v, 0, 1).reshape((v.shape[1], total_envs) + v.shape[3:])
      for k, v in finals.items()
      if k != "model_sq"
    }
    if "model_sq" in finals:
      final["model_sq"] = finals["model_sq"].sum(0)
    sums = jax.tree.map(lambda x: x.sum(0), sums)
    mean = sums["reward_sum"] / total_envs
    curves = dict(
      reward_mean=mean,
      reward_std=jnp.sqrt(jnp.maximum(sums["reward_sq"] / total_envs - mean**2, 0.0)),
      alive=sums["alive"] / total_envs,
      forward=sums["forward"] / total_envs,
    )
    return finish(final, curves)

  rollout.windows = windows  # type: ignore[attr-defined]
  jitted = jax.jit(rollout)
  jitted.windows = windows  # type: ignore[attr-defined]
  jitted.num_steps = num_steps  # type: ignore[attr-defined]
  jitted.policy_mode = config.policy_mode  # type: ignore[attr-defined]
  return jitted


def check_env_chunk(env_chunk: int | None, num_envs: int) -> None:
  """ValueError unless `env_chunk` is None or a positive divisor of `num_envs`."""
  if env_chunk is not None and (
    isinstance(env_chunk, bool)
    or not isinstance(env_chunk, (int, np.integer))
    or env_chunk < 1
    or num_envs % env_chunk
  ):
    raise ValueError(
      f"env chunk must be an integer >= 1 that divides the envs per arm ({num_envs}), "
      f"got {env_chunk!r}"
    )


def rollout_for(
  env,
  policy_fn: PolicyFn,
  spec: EnvSpec,
  config: EvalConfig,
  fitted=None,
  state_model: LinearSCM | None = None,
  mesh: Mesh | None = None,
  env_chunk: int | None = None,
):
  """`make_paired_rollout` with the NCM functions that `config.mode` needs taken from `fitted`."""
  layout = dict(state_model=state_model, mesh=mesh, env_chunk=env_chunk)
  if config.mode == "state":
    if fitted is None:
      raise ValueError("mode 'state' needs a fitted NCM")
    return make_paired_rollout(
      env,
      policy_fn,
      spec,
      config,
      weights_fn=fitted.weights_fn,
      weight_vector_fn=fitted.weight_vector_fn,
      batch_weight_vector_fn=fitted.batch_weight_vector_fn,
      **layout,
    )
  return make_paired_rollout(env, policy_fn, spec, config, **layout)


def _forward_index(spec: EnvSpec) -> int | None:
  for name in ("forward", "forward_distance", "progress"):
    if name in spec.reward_names:
      return spec.reward_names.index(name)
  return None


def run_arms(
  rollout,
  policy_params,
  W,
  ncm_params,
  lams: Sequence[float],
  taus: Sequence[float],
  key: jax.Array,
  arm_chunk: int | None = None,
  cache: Path | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
  """Runs the compiled paired rollout; returns host arrays [K, ...] and timing (compile apart from
  run).

  `arm_chunk`: the arms run in groups of this many (the last padded with copies of its final arm,
  so one executable serves every group), for grids too large to run, or to finish, at once.
  `cache`: each group's host results are written there (`arms-<first>-<end>.npz`) as it finishes,
  and a later call with the same arguments reads them instead of running them again, so a killed
  sweep resumes at its first unfinished group. Arms are independent (each starts from the same
  reset keys and draws the same policy keys), so grouped episodes are the ungrouped ones up to float
  rounding."""
  lams = np.asarray(lams, np.float32)
  taus = np.asarray(taus, np.float32)
  W = np.asarray(W, np.float32)
  K = len(lams)
  axis = getattr(rollout, "arm_axis", 0)  # 1 over stacked policies (`sweep.over_policies`)
  size = min(arm_chunk or K, K)
  compiled, parts, reused = None, [], 0
  timing = {"compile_s": 0.0, "run_s": 0.0, "env_steps": 0.0}
  for k0 in range(0, K, size):
    k1 = min(k0 + size, K)
    path = None if cache is None else Path(cache) / f"arms-{k0:04d}-{k1:04d}.npz"
    if path is not None and path.is_file():
      parts.append(storage.read_npz(path))
      reused += k1 - k0
      continue
    arms = np.minimum(np.arange(k0, k0 + size), k1 - 1)
    args = (
      policy_params,
      jnp.asarray(W[arms] if W.ndim == 3 else W),
      ncm_params,
      jnp.asarray(lams[arms]),
      jnp.asarray(taus[arms]),
      key,
    )
    if compiled is None:
      t0 = time.perf_counter()
      compiled = rollout.lower(*args).compile()
      timing["compile_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    timing["run_s"] += time.perf_counter() - t0
    host = distributed.gather(out)
    if k1 - k0 < size:  # drop the padding
      host = {k: np.take(v, np.arange(k1 - k0), axis=axis) for k, v in host.items()}
    timing["env_steps"] += float(np.sum(host["length"]))
    if path is not None:
      storage.write_npz(path, compress=True, **host)
    parts.append(host)
  host = (
    parts[0]
    if len(parts) == 1
    else {k: np.concatenate([p[k] for p in parts], axis=axis) for k in parts[0]}
  )
  timing["env_steps_per_s"] = timing["env_steps"] / max(timing["run_s"], 1e-9)
  if reused:
    timing["arms_reused"] = reused
  return host, timing


def policy_returns(
  env,
  policy_fn: PolicyFn,
  policy_params,
  spec: EnvSpec,
  num_episodes: int,
  seed: int = 0,
  num_steps: int | None = None,
) -> dict[str, Any]:
  """The uncorrected policy's returns over `num_episodes` episodes of up to `num_steps` steps.

  The rollout is the sweep's own (`make_paired_rollout` in mode "none", one arm, reset keys from
  `seed`), so a baseline's return is measured exactly as the sweep's uncorrected arm. The same
  (policy, episodes, seed, num_steps) give the same numbers.
  """
  policy_mode = getattr(policy_fn, "policy_mode", "deterministic")
  config = EvalConfig(
    num_envs=num_episodes, num_steps=num_steps, mode="none", seed=seed, policy_mode=policy_mode
  )
  rollout = make_paired_rollout(env, policy_fn, spec, config)
  W = np.zeros((spec.action_size, spec.num_rewards), np.float32)
  res, timing = run_arms(rollout, policy_params, W, None, [0.0], [1.0], jax.random.PRNGKey(seed))
  total = res["returns"][0].sum(-1)
  lo, hi = stats.mean_ci(total)
  return {
    "episodes": num_episodes,
    "seed": seed,
    "num_steps": rollout.num_steps,
    "policy_mode": policy_mode,
    "return_mean": float(total.mean()),
    "return_std": float(total.std(ddof=1)),
    "return_ci95": [lo, hi],
    "components": {
      name: float(res["returns"][0][:, k].mean()) for k, name in enumerate(spec.reward_names)
    },
    "fall_rate": float(res["fell"][0].mean()),
    "episode_length_mean": float(res["length"][0].mean()),
    "returns": total.tolist(),
    "timing": timing,
  }


def run_returns(
  run_dir, num_episodes: int, seed: int = 0, step: int | str | None = None, env=None
) -> dict[str, Any]:
  """`policy_returns` of a trained run's (or compact baseline's) deterministic policy at `step` (None:
  the latest) on `env` (default: the run's env, with the env options it was trained with)."""
  from c2net_jax.training.policy import load_policy, run_env

  if env is None:
    env = run_env(run_dir)
  policy_fn, params, spec = load_policy(run_dir, step, expect_spec=env.spec)
  return policy_returns(env, policy_fn, params, spec, num_episodes, seed=seed)
