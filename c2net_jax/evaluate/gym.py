"""A trained policy scored in Gymnasium's own MuJoCo env (CPU MuJoCo), beside its Brax-MJX return.

Our hopper and walker2d are Brax's MJX versions of the Gym-v4 tasks: the same reward terms,
termination, reset noise, dt and episode length, and the same observation layout (qpos[1:], then
qvel clipped to +-10), but other dynamics (Brax's model files integrate with Euler rather than RK4
and let fewer bodies touch the floor). Published returns (Stable-Baselines3's, the paper's) come from
Gymnasium's envs, so a policy trained here is also scored there: `gymnasium_returns` runs it
deterministically on `episodes` Gymnasium episodes in lockstep, one batched policy call per step.
Humanoid is left out: Gymnasium's Humanoid-v4 observes 376 numbers, Brax's 244.

Gymnasium (with MuJoCo support) is an optional dependency: `pip install -e ".[gym]"`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from c2net_jax.training import policy
from c2net_jax.evaluate import stats

GYMNASIUM_ENVS = {"hopper": "Hopper-v4", "walker2d": "Walker2d-v4"}


def gymnasium_env(name: str):
  """Gymnasium's env for our env `name` (ValueError for an env without a Gymnasium twin)."""
  if name not in GYMNASIUM_ENVS:
    raise ValueError(
      f"no Gymnasium twin for {name!r} with the same observations; envs: {', '.join(GYMNASIUM_ENVS)}"
    )
  try:
    import gymnasium
  except ImportError:
    raise ImportError(
      'scoring in Gymnasium needs gymnasium with MuJoCo: pip install -e ".[gym]"'
    ) from None
  return gymnasium.make(GYMNASIUM_ENVS[name])


def gymnasium_returns(
  run_dir: str | Path, episodes: int = 100, seed: int = 0, step: int | str | None = None
) -> dict[str, Any]:
  """The deterministic policy of `run_dir` on `episodes` Gymnasium episodes (reset seeds seed, seed+1, ...)."""
  spec = policy.run_spec(Path(run_dir))
  gyms = [gymnasium_env(spec.name) for _ in range(episodes)]
  policy_fn, params, spec = policy.load_policy(run_dir, step)
  act = jax.jit(jax.vmap(lambda obs: policy_fn(params, obs, jax.random.PRNGKey(0))))
  obs = np.stack([g.reset(seed=seed + i)[0] for i, g in enumerate(gyms)]).astype(np.float32)
  if obs.shape[1] != spec.obs_size:
    raise ValueError(
      f"Gymnasium's {GYMNASIUM_ENVS[spec.name]} observes {obs.shape[1]} numbers, the policy {spec.obs_size}"
    )
  returns, lengths = np.zeros(episodes), np.zeros(episodes, int)
  alive, fell = np.ones(episodes, bool), np.zeros(episodes, bool)
  while alive.any():
    actions = np.asarray(act(obs), np.float64)
    for i in np.flatnonzero(alive):
      o, r, terminated, truncated, _ = gyms[i].step(actions[i])
      obs[i], returns[i], lengths[i] = o, returns[i] + r, lengths[i] + 1
      if terminated or truncated:
        alive[i], fell[i] = False, bool(terminated)
  for g in gyms:
    g.close()
  lo, hi = stats.mean_ci(returns)
  return {
    "env": GYMNASIUM_ENVS[spec.name],
    "episodes": episodes,
    "seed": seed,
    "policy_mode": "deterministic",
    "return_mean": float(returns.mean()),
    "return_std": float(returns.std(ddof=1)),
    "return_ci95": [lo, hi],
    "fall_rate": float(fell.mean()),
    "episode_length_mean": float(lengths.mean()),
    "returns": returns.tolist(),
  }
