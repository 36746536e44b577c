"""The trained AzureLoong walking policy in plain MuJoCo C against MJX, and a GIF of it walking.

    MUJOCO_GL=egl python experiments/azureloong_mujoco_check.py

For each reset seed s in 0..E-1 the MJX env's `reset(PRNGKey(s))` gives the initial state; from it
the deterministic policy runs E episodes of up to `--steps` steps in two engines:
  mjx     the env's own `step` (MJX physics), jitted and vmapped over the E episodes
  mujoco  `envs.azureloong.mujoco_policy_rollout`: the observation built from MuJoCo's qpos/qvel by
          the env's own observation functions, the env's target filter and PD torques, `mj_step`
Domain randomisation and pushes are off in both (the env's defaults). Per engine and episode: fall
(the env's termination test), episode length, mean forward speed (base x displacement / time), path
speed (horizontal base path length / time), mean |vy| (world frame), mean base height, lateral drift
(y displacement), heading change (base yaw, end minus start), crab angle (the circular mean of the
base velocity's direction minus the base yaw: where it runs relative to where it faces), and gait
figures sampled at the 50 Hz policy rate: the fraction of steps with no foot, one foot or both feet
down (the env's contact test: the foot's lowest corner below 1 cm), touchdowns per second, and the
median horizontal speed of the sole spheres (the geoms that collide) while they touch the floor
(slip; 0 for a planted foot) and how deep they are then in the floor (MuJoCo's soft contact: the
median, and the episode's largest). The two engines' trajectories agree until the first step at
which the base positions differ by more than `--tolerance` m. 95 % CIs are Student-t over the
episodes (`c2net_jax.evaluate.stats.mean_ci`).

A GIF of the first `--gif-seconds` of the seed-0 MuJoCo episode (tracking camera, offscreen
`MUJOCO_GL=egl` or `osmesa`, every `--gif-stride`-th policy step) is written with
`c2net_jax.report.video.writers.write_gif`. Writes experiments/results/azureloong/mujoco_check.json and
walk.gif there, and prints a table.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs
from c2net_jax import storage
from c2net_jax.evaluate import stats
from c2net_jax.training.policy import load_policy
from envs import azureloong as al

POLICY = "experiments/results/baselines/azureloong_forward-ppo-paper"
OUT = "experiments/results/azureloong"


def mjx_rollouts(env, policy_fn, params, seeds, steps: int, chunk: int = 100):
  """The MJX episodes from reset(PRNGKey(s)) for s in seeds: (qpos [E, T+1, nq], qvel, done [E, T],
  reward components [E, T, K]); run in jitted chunks of `chunk` steps."""
  key = jax.random.PRNGKey(0)  # unused by the deterministic policy

  def body(state, _):
    state = jax.vmap(env.step)(state, jax.vmap(lambda o: policy_fn(params, o, key))(state.obs))
    ps = state.pipeline_state
    return state, (ps.qpos, ps.qvel, state.done, envs.reward_components(state))

  run = jax.jit(lambda s: jax.lax.scan(body, s, None, length=chunk))
  state = jax.jit(jax.vmap(env.reset))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
  init = (np.asarray(state.pipeline_state.qpos), np.asarray(state.pipeline_state.qvel))
  parts = []
  for done_steps in range(0, steps, chunk):
    t = time.perf_counter()
    state, out = run(state)
    parts.append(jax.device_get(out))
    print(f"  mjx: {done_steps + chunk} steps ({time.perf_counter() - t:.1f} s)", flush=True)
  qpos, qvel, done, comps = (np.concatenate(x, axis=0)[:steps] for x in zip(*parts))
  qpos = np.concatenate([init[0][None], qpos], axis=0).swapaxes(0, 1)
  qvel = np.concatenate([init[1][None], qvel], axis=0).swapaxes(0, 1)
  return qpos, qvel, done.swapaxes(0, 1), comps.swapaxes(0, 1), init


def feet(env, qpos: np.ndarray, qvel: np.ndarray):
  """Per step: each foot's lowest corner height [T+1, 2] (the env's contact test reads it), and the
  horizontal speed of each sole sphere (the geoms that collide) and whether it touches the floor
  (its bottom within 1 mm of it), and its bottom's height (negative: into the floor) [T+1, 8]."""
  model = env.sys.mj_model
  data = mujoco.MjData(model)
  geoms = env.model_layout.foot_geom[0]
  soles = [model.geom(f"{s}_sole{i}").id for s in "lr" for i in range(4)]
  bottom, speed, height, vel = [], [], [], np.zeros(6)
  for q, v in zip(qpos, qvel):
    data.qpos[:], data.qvel[:] = q, v
    mujoco.mj_forward(model, data)
    mat = data.geom_xmat[geoms].reshape(-1, 3, 3)
    bottom.append(al.foot_bottom(data.geom_xpos[geoms], mat, model.geom_size[geoms]))
    sp = []
    for g in soles:
      mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM, g, vel, 0)
      sp.append(np.hypot(vel[3], vel[4]))
    speed.append(sp)
    height.append(data.geom_xpos[soles, 2] - model.geom_size[soles, 0])
  height = np.asarray(height)
  return np.asarray(bottom), np.asarray(speed), height < 1e-3, height


def yaw(qpos: np.ndarray) -> np.ndarray:
  """The base's heading (rad, unwrapped) from its quaternion (w, x, y, z) at qpos[3:7]."""
  w, x, y, z = qpos[:, 3], qpos[:, 4], qpos[:, 5], qpos[:, 6]
  return np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def rhythm(down: np.ndarray, dt: float) -> dict:
  """Medians over an episode's steps of the stance time and of the time from a touchdown of one foot
  to the next of the other (foot 0 left, 1 right), from the contact flags down [T+1, 2] (s)."""
  events = [
    (t, f) for t in range(1, len(down)) for f in (0, 1) if down[t, f] and not down[t - 1, f]
  ]
  gaps = {(0, 1): [], (1, 0): []}
  for (t0, f0), (t1, f1) in zip(events[:-1], events[1:]):
    if f0 != f1:
      gaps[(f0, f1)].append((t1 - t0) * dt)
  stance = []
  for f in (0, 1):
    edges = np.diff(np.concatenate([[0], down[:, f].astype(int), [0]]))
    stance += list((np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]) * dt)
  med = lambda x: float(np.median(x)) if len(x) else None
  return {
    "stance_s": med(stance),
    "left_to_right_touchdown_s": med(gaps[(0, 1)]),
    "right_to_left_touchdown_s": med(gaps[(1, 0)]),
  }


def episode_figures(env, qpos: np.ndarray, qvel: np.ndarray, length: int, fell: bool) -> dict:
  """One episode's figures from its states qpos [length+1, nq], qvel [length+1, nv]."""
  dt = env.spec.dt
  q, v = qpos[: length + 1].astype(np.float64), qvel[: length + 1].astype(np.float64)
  bottom, sole_speed, touch, sole_z = feet(env, q, v)
  touch, sole_speed, sole_z = touch[1:], sole_speed[1:], sole_z[1:]
  down = bottom < 0.01  # the env's contact test (gait reward)
  n_down = down[1:].sum(axis=1)
  heading = yaw(q)
  travel = np.arctan2(v[1:, 1], v[1:, 0])  # the base velocity's direction
  return {
    "fell": bool(fell),
    "length": int(length),
    "forward_speed": float((q[-1, 0] - q[0, 0]) / (length * dt)),
    "path_speed": float(np.linalg.norm(np.diff(q[:, :2], axis=0), axis=1).sum() / (length * dt)),
    "mean_abs_vy": float(np.abs(v[1:, 1]).mean()),
    "base_height": float(q[1:, 2].mean()),
    "x_displacement": float(q[-1, 0] - q[0, 0]),
    "y_displacement": float(q[-1, 1] - q[0, 1]),
    "travel_direction_deg": float(np.degrees(np.arctan2(q[-1, 1] - q[0, 1], q[-1, 0] - q[0, 0]))),
    "yaw_change_deg": float(np.degrees(heading[-1] - heading[0])),
    "crab_angle_deg": float(np.degrees(np.angle(np.exp(1j * (travel - heading[1:])).mean()))),
    "no_foot_down": float((n_down == 0).mean()),
    "one_foot_down": float((n_down == 1).mean()),
    "both_feet_down": float((n_down == 2).mean()),
    "touchdowns_per_s": float((down[1:] & ~down[:-1]).sum() / (length * dt)),
    **rhythm(down, dt),
    **(
      {
        "sole_slip_speed": float(np.median(sole_speed[touch])),
        "sole_slip_over_0.2": float((sole_speed[touch] > 0.2).mean()),
        "sole_depth_median": float(-np.median(sole_z[touch])),
      }
      if touch.any()
      else dict.fromkeys(("sole_slip_speed", "sole_slip_over_0.2", "sole_depth_median"))
    ),
    "sole_depth_max": float(-sole_z.min()),
  }


def summary(rows: list[dict]) -> dict:
  """Means and 95 % CIs over episodes of each figure."""
  out = {"episodes": len(rows), "fall_rate": float(np.mean([r["fell"] for r in rows]))}
  for k in rows[0]:
    if k == "fell":
      continue
    x = np.array([np.nan if r[k] is None else r[k] for r in rows], np.float64)
    out[k] = {"mean": float(np.nanmean(x)), "ci95": list(stats.mean_ci(x[np.isfinite(x)]))}
  x = np.array([r["x_displacement"] for r in rows])
  y = np.array([r["y_displacement"] for r in rows])
  out["travel_direction_median_deg"] = float(np.median(np.degrees(np.arctan2(y, x))))
  out["episodes_farther_along_y_than_x"] = int((np.abs(y) > x).sum())
  return out


def standing(env, seconds: float = 2.0) -> dict:
  """The sole figures of the zero action standing from the settled start pose (MuJoCo C): for
  scale."""
  steps = int(round(seconds / env.spec.dt))
  q, v = al.mujoco_rollout(
    env, env.settled_qpos, np.zeros(env.sys.nv), np.zeros((steps, env.action_size))
  )
  _, speed, touch, z = feet(env, q[1:], v[1:])
  return {
    "seconds": seconds,
    "sole_slip_speed": float(np.median(speed[touch])),
    "sole_depth_median": float(-np.median(z[touch])),
    "sole_depth_max": float(-z.min()),
  }


def render_gif(env, qpos: np.ndarray, path: Path, seconds: float, stride: int, size) -> dict:
  from c2net_jax.report.video.render import OffscreenRenderer, gl_backend
  from c2net_jax.report.video.writers import write_gif

  backend = gl_backend()
  idx = range(0, min(len(qpos), int(round(seconds / env.spec.dt)) + 1), stride)
  with OffscreenRenderer(env.sys.mj_model, size[0], size[1], "track", backend) as r:
    frames = [r.render(qpos[i]) for i in idx]
  fps = 1.0 / (env.spec.dt * stride)
  write_gif(frames, path, fps)
  return {
    "path": os.path.relpath(path, ROOT),
    "frames": len(frames),
    "stride": stride,
    "fps": fps,
    "seconds": (len(frames) - 1) * stride * env.spec.dt,
    "size": list(size),
    "bytes": path.stat().st_size,
    "camera": "track",
    "gl_backend": backend,
  }


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--policy", default=POLICY)
  ap.add_argument("--episodes", type=int, default=64)
  ap.add_argument("--steps", type=int, default=1000)
  ap.add_argument("--tolerance", type=float, default=0.05, help="m, base position")
  ap.add_argument("--gif-seconds", type=float, default=10.0)
  ap.add_argument("--gif-stride", type=int, default=3)
  ap.add_argument("--out", default=OUT)
  args = ap.parse_args()
  out = ROOT / args.out
  env = envs.make("azureloong_forward")
  policy_fn, params, _ = load_policy(ROOT / args.policy, expect_spec=env.spec)
  seeds = list(range(args.episodes))

  t0 = time.perf_counter()
  mq, mv, mdone, mcomps, (q0, v0) = mjx_rollouts(env, policy_fn, params, seeds, args.steps)
  mjx_s = time.perf_counter() - t0

  key = jax.random.PRNGKey(0)
  act = jax.jit(lambda o: policy_fn(params, o, key))
  t0 = time.perf_counter()
  cq = [al.mujoco_policy_rollout(env, act, q0[e], v0[e], args.steps) for e in range(len(seeds))]
  mujoco_s = time.perf_counter() - t0

  rows = {"mjx": [], "mujoco": []}
  agree, returns, comps = [], [], []
  for e in range(len(seeds)):
    d = np.nonzero(mdone[e] > 0)[0]
    m_len = int(d[0]) + 1 if len(d) else args.steps
    rows["mjx"].append(episode_figures(env, mq[e], mv[e], m_len, len(d) > 0))
    comps.append(mcomps[e, :m_len].sum(axis=0))
    returns.append(float(comps[-1].sum()))
    c = cq[e]
    c_len = len(c.actions)
    rows["mujoco"].append(episode_figures(env, c.qpos, c.qvel, c_len, c.fallen))
    n = min(m_len, c_len) + 1
    gap = np.linalg.norm(mq[e, :n, :3] - c.qpos[:n, :3], axis=-1)
    over = np.nonzero(gap > args.tolerance)[0]
    agree.append(int(over[0]) if len(over) else None)
  comp_mean = dict(zip(env.spec.reward_names, np.mean(comps, axis=0).tolist()))

  gif = render_gif(env, cq[0].qpos, out / "walk.gif", args.gif_seconds, args.gif_stride, (320, 240))

  result = {
    "policy": args.policy,
    "policy_mode": "deterministic",
    "env": env.spec.name,
    "env_config": env.spec.config,
    "settings": {
      "episodes": len(seeds),
      "reset_seeds": seeds,
      "max_steps": args.steps,
      "dt": env.spec.dt,
      "command_vx": env.config.command_vx,
      "domain_randomisation": "off (env default; both engines)",
      "pushes": "off (env default; both engines)",
      "divergence_tolerance_m": args.tolerance,
      "contact_test": "sole below 0.01 m, at the 50 Hz policy rate",
      "ci": "95 % Student-t over episodes (c2net_jax.evaluate.stats.mean_ci)",
    },
    "mjx": {
      **summary(rows["mjx"]),
      "return": {"mean": float(np.mean(returns)), "ci95": list(stats.mean_ci(returns))},
      "return_x_displacement_correlation": float(
        np.corrcoef(returns, [r["x_displacement"] for r in rows["mjx"]])[0, 1]
      ),
      "reward_components_per_episode": comp_mean,
      "wall_s": mjx_s,
    },
    "mujoco": {**summary(rows["mujoco"]), "wall_s": mujoco_s},
    "agreement": {
      "first_step_base_apart": agree,
      "meaning": f"first policy step at which the MJX and MuJoCo base positions differ by more "
      f"than {args.tolerance} m (None: never within the episode)",
    },
    "episodes": {"mjx": rows["mjx"], "mujoco": rows["mujoco"], "mjx_return": returns},
    "standing_zero_action_mujoco": standing(env),
    "gif": gif,
    "command": " ".join(
      [f"MUJOCO_GL={os.environ['MUJOCO_GL']}"] * ("MUJOCO_GL" in os.environ)
      + ["python", "experiments/azureloong_mujoco_check.py"]
      + sys.argv[1:]
    ),
    "cpu": {k: v for k, v in storage.host_cpu().items() if k != "flags"},
    "jax_backend": jax.default_backend(),
    "packages": {**storage.package_versions(), "pillow": _version("pillow")},
  }
  storage.write_json(out / "mujoco_check.json", result)

  fmt = lambda s, k, p=2: f"{s[k]['mean']:.{p}f} [{s[k]['ci95'][0]:.{p}f}, {s[k]['ci95'][1]:.{p}f}]"
  print(
    f"\n{len(seeds)} episodes of up to {args.steps} steps, deterministic policy, cmd vx "
    f"{env.config.command_vx} m/s"
  )
  print(f"{'':22s} {'MJX':>26s} {'MuJoCo C':>26s}")
  print(
    f"{'fall rate':22s} {result['mjx']['fall_rate']:>26.2f} {result['mujoco']['fall_rate']:>26.2f}"
  )
  for k, label in [
    ("length", "episode length"),
    ("forward_speed", "forward speed (m/s)"),
    ("path_speed", "path speed (m/s)"),
    ("mean_abs_vy", "mean |vy| (m/s)"),
    ("base_height", "base height (m)"),
    ("y_displacement", "lateral drift (m)"),
    ("yaw_change_deg", "heading change (deg)"),
    ("crab_angle_deg", "crab angle (deg)"),
    ("no_foot_down", "no foot down"),
    ("both_feet_down", "both feet down"),
    ("touchdowns_per_s", "touchdowns per s"),
    ("sole_slip_speed", "sole speed in contact"),
    ("sole_depth_median", "sole depth (m)"),
    ("sole_depth_max", "deepest sole (m)"),
  ]:
    print(f"{label:22s} {fmt(result['mjx'], k):>26s} {fmt(result['mujoco'], k):>26s}")
  print(
    f"MJX return {result['mjx']['return']['mean']:.1f}; velocity_tracking "
    f"{comp_mean['velocity_tracking']:.1f}, forward_distance {comp_mean['forward_distance']:.1f}"
  )
  print(f"base within {args.tolerance} m until step: {agree}")
  print(
    f"GIF {gif['path']}: {gif['frames']} frames, {gif['bytes'] / 1e6:.2f} MB; "
    f"wall: mjx {mjx_s:.0f} s, mujoco {mujoco_s:.0f} s"
  )


def _version(name: str) -> str | None:
  import importlib.metadata

  try:
    return importlib.metadata.version(name)
  except importlib.metadata.PackageNotFoundError:
    return None


if __name__ == "__main__":
  main()
