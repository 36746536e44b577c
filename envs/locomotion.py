"""Hopper, Walker2d and Humanoid (the Gym-v4 tasks) on the MJX backend.

Brax's implementations are the reference; they are wrapped, not rewritten. What is added is the
reward split as a vector and a human-readable name for every observation and action dimension,
derived from the MJCF's joint and body names and from the layout of each env's `_get_obs`.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import warnings
from pathlib import Path
from typing import Any

import jax
import mujoco

# MJX prints "Failed to import warp" when the optional warp backend is absent, and Brax warns that
# its own pipelines are unmaintained; neither applies here (we use the MJX backend).
with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
  warnings.simplefilter("ignore")
  from brax.envs import hopper as brax_hopper
  from brax.envs import humanoid as brax_humanoid
  from brax.envs import walker2d as brax_walker2d

from envs.base import ComponentEnv
from envs.spec import EnvSpec, check_options

# Brax's physics pipelines; "mjx" (MuJoCo's) is the default. The others are Brax's own simulators, kept as an
# override for comparisons (their dynamics differ from MuJoCo's).
BACKENDS = ("mjx", "generalized", "positional", "spring")

# Planar root joints of hopper/walker2d: names that say what the coordinate is.
_PLANAR_ROOT = {"rootx": "torso_x", "rootz": "torso_z", "rooty": "torso_angle"}


def _joint_names(model: mujoco.MjModel) -> list[str]:
  return [model.joint(i).name for i in range(model.njnt)]


def planar_names(model: mujoco.MjModel) -> tuple[str, ...]:
  """Observation names of Brax's hopper/walker2d: qpos[1:] (z replaced by torso height), clipped qvel."""
  joints = _joint_names(model)
  pos = [_PLANAR_ROOT.get(j, f"{j}_angle") for j in joints][1:]
  vel = [_PLANAR_ROOT.get(j, j) + "_vel" for j in joints]
  return tuple(pos + vel)


def humanoid_names(model: mujoco.MjModel) -> tuple[str, ...]:
  """Observation names of Brax's humanoid (244 dims): qpos[2:], qvel, com inertia, com velocity, actuator forces."""
  joints = _joint_names(model)[1:]  # after the free joint
  bodies = [model.body(i).name for i in range(1, model.nbody)]
  pos = ["torso_z", "torso_qw", "torso_qx", "torso_qy", "torso_qz"] + [f"{j}_angle" for j in joints]
  root_vel = ["torso_vx", "torso_vy", "torso_vz", "torso_wx", "torso_wy", "torso_wz"]
  vel = root_vel + [f"{j}_vel" for j in joints]
  inertia = [
    f"{b}_cinert_{k}"
    for b in bodies
    for k in ("ixx", "ixy", "ixz", "iyx", "iyy", "iyz", "izx", "izy", "izz", "mass")
  ]
  com_vel = [f"{b}_cvel_{k}" for b in bodies for k in ("vx", "vy", "vz", "wx", "wy", "wz")]
  force = [f"{d}_qfrc_actuator" for d in root_vel + joints]
  return tuple(pos + vel + inertia + com_vel + force)


def _actuator_names(model: mujoco.MjModel) -> tuple[str, ...]:
  names = []
  for i in range(model.nu):
    name = model.actuator(i).name
    if not name:  # walker2d's actuators are unnamed: use the joint they drive
      name = model.joint(model.actuator_trnid[i, 0]).name
    names.append(name + "_torque")
  return tuple(names)


def _options(cls) -> dict[str, Any]:
  sig = inspect.signature(cls.__init__)
  return {k: p.default for k, p in sig.parameters.items() if k not in ("self", "kwargs")}


def _check_overrides(
  name: str, cls, overrides: dict[str, Any], extra: tuple[str, ...] = ("n_frames", "debug")
) -> dict[str, Any]:
  allowed = set(_options(cls)) | set(extra)
  check_options(name, overrides, allowed)
  resolved = {k: v for k, v in _options(cls).items()}
  resolved["backend"] = (
    "mjx"  # Brax's own default is its "generalized" pipeline, not MuJoCo's physics
  )
  resolved.update(overrides)
  if resolved["backend"] not in BACKENDS:
    raise ValueError(
      f"{name}: unknown backend {resolved['backend']!r}; backends: {', '.join(BACKENDS)}"
    )
  return resolved


# `model`: whose MuJoCo model the physics steps. "brax" (the default): Brax's model files (Euler
# integrator, only the feet and walker's torso collide, 4 solver iterations for hopper). "gymnasium":
# Gymnasium's own Hopper-v4 / Walker2d-v4 models (RK4, every geom collides with the floor, MuJoCo's
# default solver), copied in envs/assets/gymnasium/, stepped by MJX; Brax's task code (rewards,
# termination, reset noise, observation) is unchanged and is Gymnasium's v4 task.
MODELS = ("brax", "gymnasium")
_GYMNASIUM_XML = Path(__file__).resolve().parent / "assets" / "gymnasium"


def _gymnasium_system(name: str):
  from brax.io import mjcf as brax_mjcf

  model = mujoco.MjModel.from_xml_path(str(_GYMNASIUM_XML / f"{name}.xml"))
  with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    return brax_mjcf.load_model(model)


# The reward split of every task here, and per task: Brax's env class, the metric key of each
# component of _REWARD_NAMES, and the names of its observation dimensions.
_REWARD_NAMES = ("forward", "healthy", "ctrl")
_PLANAR_KEYS = ("reward_forward", "reward_healthy", "reward_ctrl")
_HUMANOID_KEYS = ("reward_linvel", "reward_alive", "reward_quadctrl")
_TASKS = {
  "hopper": (brax_hopper.Hopper, _PLANAR_KEYS, planar_names),
  "walker2d": (brax_walker2d.Walker2d, _PLANAR_KEYS, planar_names),
  "humanoid": (brax_humanoid.Humanoid, _HUMANOID_KEYS, humanoid_names),
}


def _make(name: str, **overrides) -> ComponentEnv:
  cls, metric_keys, names_fn = _TASKS[name]
  model_source = overrides.pop("model", "brax")
  if model_source not in MODELS or (
    model_source == "gymnasium" and name not in ("hopper", "walker2d")
  ):
    have = MODELS if name in ("hopper", "walker2d") else ("brax",)
    raise ValueError(f"{name}: unknown model {model_source!r}; models: {', '.join(have)}")
  resolved = _check_overrides(name, cls, overrides)
  with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Brax System, piplines")
    env = cls(**resolved)
  if model_source == "gymnasium":
    if resolved["backend"] != "mjx":
      raise ValueError(f"{name}: model 'gymnasium' runs on the mjx backend only")
    env.sys = _gymnasium_system(name)
  resolved["model"] = model_source
  model = env.sys.mj_model
  spec = EnvSpec(
    name=name,
    # Brax's `observation_size` runs reset op by op (a minute for humanoid on MJX); its shape alone is enough.
    obs_size=int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1]),
    action_size=int(env.action_size),
    dt=float(env.dt),
    state_names=names_fn(model),
    action_names=_actuator_names(model),
    reward_names=_REWARD_NAMES,
    episode_length=1000,
    config={
      k: v
      for k, v in resolved.items()
      if isinstance(v, (int, float, str, bool, tuple, list, type(None)))
    },
  )
  return ComponentEnv(env, spec, metric_keys)


def _factory(name: str, doc: str):
  """The registry's factory of task `name`: `make_<name>(**overrides)`, documented by `doc`."""

  def make(**overrides) -> ComponentEnv:
    return _make(name, **overrides)

  make.__name__ = make.__qualname__ = f"make_{name}"
  make.__doc__ = doc
  return make


make_hopper = _factory(
  "hopper",
  "Hopper-v4 on MJX: reward = forward + healthy + ctrl (ctrl is the negative control cost).",
)
make_walker2d = _factory("walker2d", "Walker2d-v4 on MJX: reward = forward + healthy + ctrl.")
make_humanoid = _factory(
  "humanoid", "Humanoid-v4 on MJX (Brax's 244-dim observation): reward = forward + healthy + ctrl."
)
