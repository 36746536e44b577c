"""MuJoCo Playground's DM Control Suite as registered envs: `envs.make("playground:CheetahRun")`.

MuJoCo Playground (the `playground` package, optional extra `.[playground]`) ships the DM Control
Suite's models inside the package; its locomotion and manipulation robots need MuJoCo Menagerie
models that it downloads when such an env is built, so only the DM Control Suite is offered here
(nothing is ever downloaded). Each task runs on MJX's JAX implementation (`impl="jax"`; Playground's
own default is Warp).

`PlaygroundEnv` adapts Playground's `mjx_env.MjxEnv` (reset(rng) -> State(data, obs, reward, done,
metrics, info)) to the Brax `Env` every registered env is, with the MJX data as the Brax state's
`pipeline_state`, so Brax's training wrappers, the collector and the paired rollout take it as is.
What is added, as for the other envs: an `EnvSpec` whose state and action variables are named from
the MuJoCo model along the layout of each task's `_get_obs` (`mujoco_playground/_src/
dm_control_suite/<domain>.py`), and the reward split in `state.info["reward_components"]`. A DM
Control reward is mostly a product of tolerance terms (`upright * centered * ...`), which no sum of
components reproduces, so such a task has one component, `reward`, the total; a task whose reward
is a weighted sum of the terms it writes to `metrics` (FishSwim) is split into those terms.
Tasks with one actuator (AcrobotSwingup, CartpoleBalance/Swingup, PendulumSwingup) can be collected
and swept, but the correction cannot change their action: it re-weights actions relative to each
other, and the one weight of one action is always 1.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State

from envs.base import REWARD_COMPONENTS, SpecSized
from envs.spec import EnvSpec, check_options

PREFIX = "playground"
# `mujoco_playground.dm_control_suite.ALL_ENVS` of playground 0.2.0, so that `c2net envs` lists the
# tasks without importing Playground (or needing it installed).
DM_CONTROL_SUITE = (
  "AcrobotSwingup",
  "AcrobotSwingupSparse",
  "BallInCup",
  "CartpoleBalance",
  "CartpoleBalanceSparse",
  "CartpoleSwingup",
  "CartpoleSwingupSparse",
  "CheetahRun",
  "FingerSpin",
  "FingerTurnEasy",
  "FingerTurnHard",
  "FishSwim",
  "HopperHop",
  "HopperStand",
  "HumanoidStand",
  "HumanoidWalk",
  "HumanoidRun",
  "PendulumSwingup",
  "PointMass",
  "ReacherEasy",
  "ReacherHard",
  "SwimmerSwimmer6",
  "WalkerRun",
  "WalkerStand",
  "WalkerWalk",
)
INSTALL = "pip install 'c2net-jax[playground]' (or: pip install --no-deps playground==0.2.0 lxml)"

# Tasks whose reward is a weighted sum of terms their step writes to `metrics`: (component name,
# metric key, weight). FishSwim: `(7 * in_target + is_upright) / 8` (fish.py, `_get_reward`).
REWARD_SPLITS: dict[str, tuple[tuple[str, str, float], ...]] = {
  "FishSwim": (("in_target", "reward/in_target", 7 / 8), ("upright", "reward/upright", 1 / 8)),
}
# Options fixed by the adapter: MJX's JAX implementation, state observations.
_FIXED = ("impl", "vision", "vision_config")


def task_names() -> tuple[str, ...]:
  """The registry names of the Playground tasks offered (`playground:<task>`)."""
  return tuple(f"{PREFIX}:{task}" for task in DM_CONTROL_SUITE)


def installed() -> bool:
  """Whether MuJoCo Playground can be imported."""
  import importlib.util

  return importlib.util.find_spec("mujoco_playground") is not None


def _suite():
  """`mujoco_playground.dm_control_suite`, imported without its model compiler's notices; a
  ValueError saying how to install it when it is absent."""
  try:
    with contextlib.redirect_stdout(io.StringIO()):
      from mujoco_playground import dm_control_suite
  except ImportError as e:
    raise ValueError(f"the {PREFIX}: envs need MuJoCo Playground: {INSTALL} ({e})") from None
  return dm_control_suite


# --- variable names --------------------------------------------------------------------------------

_AXES = "xyz"


def _qpos_names(model: mujoco.MjModel, joints=None) -> list[str]:
  """One name per qpos entry of `joints` (default all): a hinge's angle, a slide's position, a
  free joint's position and quaternion, a ball joint's quaternion."""
  out = []
  for j in range(model.njnt) if joints is None else joints:
    name, kind = model.joint(j).name, int(model.jnt_type[j])
    if kind == mujoco.mjtJoint.mjJNT_FREE:
      out += [f"{name}_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    elif kind == mujoco.mjtJoint.mjJNT_BALL:
      out += [f"{name}_{c}" for c in ("qw", "qx", "qy", "qz")]
    else:
      out.append(f"{name}_angle" if kind == mujoco.mjtJoint.mjJNT_HINGE else f"{name}_pos")
  return out


def _qvel_names(model: mujoco.MjModel) -> list[str]:
  """One name per qvel entry (degree of freedom)."""
  out = []
  for j in range(model.njnt):
    name, kind = model.joint(j).name, int(model.jnt_type[j])
    if kind == mujoco.mjtJoint.mjJNT_FREE:
      out += [f"{name}_{c}" for c in ("vx", "vy", "vz", "wx", "wy", "wz")]
    elif kind == mujoco.mjtJoint.mjJNT_BALL:
      out += [f"{name}_{c}" for c in ("wx", "wy", "wz")]
    else:
      out.append(f"{name}_vel")
  return out


def _body(model: mujoco.MjModel, i: int) -> str:
  return model.body(int(i)).name


def _xmat(body: str, row: int, col: int) -> str:
  """Entry (row, col) of a body's rotation matrix: world axis `row` of body axis `col` (dm_control
  names these xx, xz, zz, ...)."""
  return f"{body}_{_AXES[row]}{_AXES[col]}"


def _vec(prefix: str, axes: str = _AXES) -> list[str]:
  return [f"{prefix}_{a}" for a in axes]


def _sensor(model: mujoco.MjModel, name: str) -> list[str]:
  dim = int(model.sensor_dim[model.sensor(name).id])
  return [name] if dim == 1 else _vec(name, _AXES[:dim])


def _acrobot(m, task):
  arms = ("upper_arm", "lower_arm")
  horizontal = [_xmat(b, 0, 2) for b in arms]
  vertical = [_xmat(b, 2, 2) for b in arms]
  return horizontal + vertical + _qvel_names(m)


def _cartpole(m, task):
  slider = next(j for j in range(m.njnt) if m.joint(j).name == "slider")
  poles = [_body(m, b) for b in range(2, m.nbody)]
  return (
    _qpos_names(m, [slider])
    + [f"{p}_cos" for p in poles]
    + [f"{p}_sin" for p in poles]
    + _qvel_names(m)
  )


def _planar(m, task):  # cheetah: qpos[1:], qvel
  return _qpos_names(m)[1:] + _qvel_names(m)


def _hopper(m, task):  # qpos[1:], qvel, log1p of the two touch sensors
  return _qpos_names(m)[1:] + _qvel_names(m) + ["touch_toe", "touch_heel"]


def _qpos_qvel(m, task):  # ball_in_cup, point_mass
  return _qpos_names(m) + _qvel_names(m)


def _finger(m, task):
  names = ["proximal_angle", "distal_angle", "tip_x", "tip_z"] + _qvel_names(m)
  names += ["touchtop", "touchbottom"]
  if task.startswith("FingerTurn"):
    names += ["target_x", "target_z", "tip_to_target_dist"]
  return names


def _fish(m, task):
  joints = ["tail1", "tail_twist", "tail2", "finright_roll", "finright_pitch"]
  joints += ["finleft_roll", "finleft_pitch"]  # fish.py `_JOINTS`
  ids = [m.joint(j).id for j in joints]
  return ["torso_zz"] + _qpos_names(m, ids) + _vec("mouth_to_target") + _qvel_names(m)


def _humanoid(m, task):
  extremities = ("left_hand", "left_foot", "right_hand", "right_foot")
  return (
    _qpos_names(m)[7:]
    + ["head_height"]
    + [n for e in extremities for n in _vec(e)]  # in the torso's frame
    + [_xmat("torso", 2, c) for c in range(3)]
    + _vec("com_vel")
    + _qvel_names(m)
  )


def _pendulum(m, task):
  return [_xmat("pole", 0, 2), _xmat("pole", 2, 2), "hinge_vel"]


def _reacher(m, task):
  return _qpos_names(m) + _vec("finger_to_target", "xy") + _qvel_names(m)


def _swimmer(m, task):
  # body velocities: sensordata[12:] in pairs of (velocimeter, gyro) sensors, their vx, vy and wz.
  velocimeters = [
    i
    for i in range(m.nsensor)
    if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_VELOCIMETER and m.sensor_adr[i] >= 12
  ]
  bodies = [_body(m, m.site_bodyid[m.sensor_objid[i]]) for i in velocimeters]
  velocities = [f"{b}_{c}" for b in bodies for c in ("vx", "vy", "wz")]
  return _qpos_names(m)[3:] + _vec("nose_to_target", "xy") + velocities


def _walker(m, task):
  orientations = [_xmat(_body(m, b), 0, c) for b in range(1, m.nbody) for c in (0, 2)]
  return orientations + ["torso_zz"] + _qvel_names(m)


# The observation layout of each domain's `_get_obs`, by the module its env class lives in.
_LAYOUTS: dict[str, Callable[[mujoco.MjModel, str], list[str]]] = {
  "acrobot": _acrobot,
  "ball_in_cup": _qpos_qvel,
  "cartpole": _cartpole,
  "cheetah": _planar,
  "finger": _finger,
  "fish": _fish,
  "hopper": _hopper,
  "humanoid": _humanoid,
  "pendulum": _pendulum,
  "point_mass": _qpos_qvel,
  "reacher": _reacher,
  "swimmer": _swimmer,
  "walker": _walker,
}


def state_names(env, task: str, obs_size: int) -> tuple[str, ...]:
  """The names of a Playground env's observation; a ValueError when the layout does not fit its size
  (a Playground release whose observation changed)."""
  domain = type(env).__module__.rsplit(".", 1)[-1]
  if domain not in _LAYOUTS:
    return tuple(f"obs_{i}" for i in range(obs_size))
  names = tuple(_LAYOUTS[domain](env.mj_model, task))
  if len(names) != obs_size:
    raise ValueError(
      f"{PREFIX}:{task}: {len(names)} state names for an observation of {obs_size} (its layout in "
      f"this Playground release differs from the one named here)"
    )
  return names


def action_names(model: mujoco.MjModel) -> tuple[str, ...]:
  names = []
  for i in range(model.nu):
    name = model.actuator(i).name or model.joint(model.actuator_trnid[i, 0]).name
    names.append(f"{name}_ctrl")
  return tuple(names)


# --- the adapter -----------------------------------------------------------------------------------


def _strong(tree):
  """`tree` with every leaf strongly typed (Playground's `done` and reward are built weakly typed in
  some tasks), so a jitted step returns the types its input had."""
  return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.result_type(x)), tree)


class PlaygroundEnv(SpecSized, Env):
  """A Playground `MjxEnv` as a Brax `Env` with a spec and a reward split (see the module docstring)."""

  def __init__(self, env, spec: EnvSpec, split: tuple[tuple[str, str, float], ...] | None):
    super().__init__(spec)
    self._env = env
    self._split = split

  @property
  def playground_env(self):
    """The Playground env itself (its `mj_model`, `mjx_model`, rendering)."""
    return self._env

  @property
  def backend(self) -> str:
    return "mjx"

  @property
  def dt(self) -> float:
    return self.spec.dt

  def _components(self, reward, metrics) -> jax.Array:
    if self._split is None:
      return jnp.asarray(reward, jnp.float32)[None]
    return jnp.stack([w * jnp.asarray(metrics[key], jnp.float32) for _, key, w in self._split])

  def _to_brax(self, s) -> State:
    comps = self._components(s.reward, s.metrics)
    info = dict(s.info)
    info[REWARD_COMPONENTS] = comps
    reward = jnp.sum(comps) if self._split is not None else jnp.asarray(s.reward, jnp.float32)
    done = jnp.asarray(s.done, jnp.float32)
    return _strong(
      State(
        pipeline_state=s.data,
        obs=s.obs,
        reward=reward,
        done=done,
        metrics=dict(s.metrics),
        info=info,
      )
    )

  def reset(self, rng: jax.Array) -> State:
    return self._to_brax(self._env.reset(rng))

  def step(self, state: State, action: jax.Array) -> State:
    from mujoco_playground import State as PlaygroundState

    s = PlaygroundState(
      data=state.pipeline_state,
      obs=state.obs,
      reward=state.reward,
      done=state.done,
      metrics=dict(state.metrics),
      info=dict(state.info),
    )
    return self._to_brax(self._env.step(s, action))


def _load_quietly(suite, task: str, config):
  """`suite.load` with MuJoCo's notice that CheetahRun's model uses a deprecated compiler attribute
  (`settotalmass`) left out; any other MuJoCo warning is passed on as a Python warning."""
  import warnings

  notes: list[str] = []
  previous = mujoco.get_mju_user_warning()
  mujoco.set_mju_user_warning(notes.append)
  try:
    env = suite.load(task, config=config)
  finally:
    mujoco.set_mju_user_warning(previous)
  for note in notes:
    if "'settotalmass' is deprecated" not in note:
      warnings.warn(f"MuJoCo, building {PREFIX}:{task}: {note}", stacklevel=3)
  return env


def _plain(v: Any) -> bool:
  return isinstance(v, (int, float, str, bool, type(None)))


def make_playground(task: str, **overrides: Any) -> PlaygroundEnv:
  """The Playground DM Control Suite task `task` (e.g. "CheetahRun") on MJX's JAX implementation.

  `overrides` set the task's config fields (Playground's `default_config()`: episode_length,
  ctrl_dt, sim_dt, action_repeat, ...); impl and vision are fixed by the adapter."""
  name = f"{PREFIX}:{task}"
  if task not in DM_CONTROL_SUITE:
    raise ValueError(
      f"unknown env {name!r}; Playground tasks offered (its DM Control Suite; locomotion and "
      f"manipulation need MuJoCo Menagerie downloads): {', '.join(DM_CONTROL_SUITE)}"
    )
  suite = _suite()
  config = suite.get_default_config(task)
  allowed = sorted(k for k in config.keys() if k not in _FIXED)
  check_options(name, overrides, allowed)
  config.update_from_flattened_dict({**overrides, "impl": "jax"})
  env = _load_quietly(suite, task, config)
  model = env.mj_model
  ranges = model.actuator_ctrlrange[model.actuator_ctrllimited.astype(bool)]
  if model.actuator_ctrllimited.all() and not (np.all(ranges == [-1.0, 1.0])):
    raise ValueError(f"{name}: actuator control ranges other than [-1, 1] are not supported")
  obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs
  if not hasattr(obs, "shape") or obs.ndim != 1:
    raise ValueError(f"{name}: only a flat state observation is supported")
  obs_size = int(obs.shape[-1])
  split = REWARD_SPLITS.get(task)
  spec = EnvSpec(
    name=name,
    obs_size=obs_size,
    action_size=int(env.action_size),
    dt=float(env.dt),
    state_names=state_names(env, task, obs_size),
    action_names=action_names(model),
    reward_names=tuple(c for c, _, _ in split) if split else ("reward",),
    episode_length=int(config.episode_length),
    config={
      "task": task,
      **{k: v for k, v in config.items() if k != "vision_config" and _plain(v)},
    },
  )
  return PlaygroundEnv(env, spec, split)
