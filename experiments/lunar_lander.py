"""LunarLander data for Table 1: a Transitions dataset from Gymnasium's continuous LunarLander-v3.

There is no JAX version of this env (Box2D), so it is not in the env registry (`envs`): this script only
builds an `EnvSpec` and rolls Gymnasium's env in Python to produce a `Transitions` dataset that the
discovery and NCM stages read like any other.

Behaviour policy: Gymnasium's own heuristic controller (`gymnasium.envs.box2d.lunar_lander.heuristic`)
plus i.i.d. Gaussian noise of std `noise_std` on each action, clipped to [-1, 1]. The heuristic lands
most of the time, the noise makes every action dimension vary independently of the state so its
effects are identifiable.

Reward split, derived from `LunarLander.step` (Gymnasium 1.x). Gymnasium's reward is
`shaping(s_t+1) - shaping(s_t) - 0.3 m_power - 0.03 s_power` with
`shaping(s) = -100 |(x, y)| - 100 |(vx, vy)| - 100 |angle| + 10 left_leg + 10 right_leg`, and on a
terminal step it is *replaced* by -100 (crash / out of view) or +100 (lander at rest). The components:

  getting_close: the change of -100 |(x, y)| - 100 |(vx, vy)| (approach the pad, slow down);
  balancing:     the change of -100 |angle|;
  fuel:          -0.3 m_power - 0.03 s_power (m_power in {0} U [0.5, 1] when action[0] > 0,
                 s_power in {0} U [0.5, 1] when |action[1]| > 0.5, as in Gymnasium);
  landing:       the change of 10 (left_leg + right_leg) on ordinary steps, and the terminal +-100
                 on a terminal step, where all other components are 0 (Gymnasium drops them there).

The shaping terms are recomputed from the float32 observations, so they differ from Gymnasium's
float64 values by rounding; that residual (recorded as `meta["max_split_residual"]`, ~1e-5) is added
to `getting_close` so the components sum exactly to Gymnasium's reward.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from c2net_jax.collect import CollectConfig
from envs.spec import EnvSpec

STATE_NAMES = (
  "x",
  "y",
  "vx",
  "vy",
  "angle",
  "angular_velocity",
  "left_leg_contact",
  "right_leg_contact",
)
ACTION_NAMES = ("main_engine", "lateral_engine")
REWARD_NAMES = ("getting_close", "balancing", "fuel", "landing")
FPS = 50  # gymnasium.envs.box2d.lunar_lander.FPS


def lunar_lander_spec(episode_length: int = 1000) -> EnvSpec:
  """The spec of continuous LunarLander-v3 (Gymnasium's TimeLimit is 1000 steps)."""
  return EnvSpec(
    name="lunar_lander",
    obs_size=8,
    action_size=2,
    dt=1.0 / FPS,
    state_names=STATE_NAMES,
    action_names=ACTION_NAMES,
    reward_names=REWARD_NAMES,
    episode_length=episode_length,
    config={"gym_id": "LunarLander-v3", "continuous": True},
  )


def _shaping_parts(s: np.ndarray) -> np.ndarray:
  """[..., 3]: the distance+speed, angle and leg-contact parts of Gymnasium's shaping potential."""
  s = np.asarray(s, np.float64)
  close = -100 * np.sqrt(s[..., 0] ** 2 + s[..., 1] ** 2) - 100 * np.sqrt(
    s[..., 2] ** 2 + s[..., 3] ** 2
  )
  return np.stack([close, -100 * np.abs(s[..., 4]), 10 * s[..., 6] + 10 * s[..., 7]], axis=-1)


def fuel_cost(action: np.ndarray) -> np.ndarray:
  """-0.3 m_power - 0.03 s_power of (clipped) continuous actions [..., 2], as in `LunarLander.step`."""
  a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
  m_power = np.where(a[..., 0] > 0.0, (np.clip(a[..., 0], 0.0, 1.0) + 1.0) * 0.5, 0.0)
  s_power = np.where(np.abs(a[..., 1]) > 0.5, np.clip(np.abs(a[..., 1]), 0.5, 1.0), 0.0)
  return -0.3 * m_power - 0.03 * s_power


def split_reward(
  obs, action, next_obs, reward: float, terminated: bool
) -> tuple[np.ndarray, float]:
  """The 4 components of one step's reward and the rounding residual folded into `getting_close`."""
  if terminated:
    return np.array([0.0, 0.0, 0.0, reward]), 0.0
  d = _shaping_parts(next_obs) - _shaping_parts(obs)
  comps = np.array([d[0], d[1], float(fuel_cost(action)), d[2]])
  residual = float(reward - comps.sum())
  comps[0] += residual
  return comps, residual


def collect_lunar_lander(config: CollectConfig = CollectConfig(noise_std=0.3)):
  """Rolls heuristic + noise in LunarLander-v3 until `num_transitions` steps; returns `Transitions`.
  `config` is the library's `CollectConfig`: its `episode_length` (None: the spec's) is the time
  limit; `num_envs` does not apply (one Gymnasium env, stepped serially)."""
  import gymnasium as gym
  from gymnasium.envs.box2d.lunar_lander import heuristic

  from c2net_jax.data import Transitions, discounted_returns

  given = config.episode_length
  spec = lunar_lander_spec() if given is None else lunar_lander_spec(given)
  env = gym.make("LunarLander-v3", continuous=True, max_episode_steps=spec.episode_length)
  rng = np.random.default_rng(config.seed)
  cols: dict[str, list] = {
    k: [] for k in ("obs", "action", "next_obs", "rewards", "done", "episode_id", "returns")
  }
  n, episode, max_res, outcomes = 0, 0, 0.0, {"landed": 0, "crashed": 0, "truncated": 0, "cut": 0}
  while n < config.num_transitions:
    obs, _ = env.reset(seed=config.seed * 100_003 + episode)
    ep: dict[str, list] = {k: [] for k in ("obs", "action", "next_obs", "rewards", "done")}
    while True:
      a = np.clip(
        heuristic(env, obs) + config.noise_std * rng.standard_normal(2), -1.0, 1.0
      ).astype(np.float32)
      next_obs, reward, terminated, truncated, _ = env.step(a)
      comps, res = split_reward(obs, a, next_obs, float(reward), terminated)
      max_res = max(max_res, abs(res))
      for k, v in zip(ep, (obs, a, next_obs, comps, float(terminated))):
        ep[k].append(v)
      n += 1
      obs = next_obs
      if terminated or truncated or n >= config.num_transitions:
        key = (
          ("landed" if reward > 0 else "crashed")
          if terminated
          else ("truncated" if truncated else "cut")
        )
        outcomes[key] += 1
        break
    rewards = np.asarray(ep["rewards"], np.float32)
    ended = np.zeros((len(rewards), 1), bool)
    ended[-1] = True
    cols["returns"].append(discounted_returns(rewards[:, None, :], ended, config.gamma)[:, 0])
    for k in ("obs", "action", "next_obs"):
      cols[k].append(np.asarray(ep[k], np.float32))
    cols["rewards"].append(rewards)
    cols["done"].append(np.asarray(ep["done"], np.float32))
    cols["episode_id"].append(np.full(len(rewards), episode, np.int64))
    episode += 1
  env.close()
  arrays = {k: np.concatenate(v) for k, v in cols.items()}
  meta: dict[str, Any] = {
    "source": "gymnasium LunarLander-v3 (continuous)",
    "policy": "heuristic + gaussian noise",
    "collect": dataclasses.asdict(config),
    "episodes": episode,
    "outcomes": outcomes,
    "max_split_residual": max_res,
    "gymnasium_version": gym.__version__,
  }
  return Transitions(spec=spec, meta=meta, **arrays)
