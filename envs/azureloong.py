"""AzureLoong (OpenLoong) full-size humanoid on MJX: stepping in place, walking forward, and teams.

The robot model is `envs/assets/azureloong/azureloong.xml` (Apache-2.0, derived from the upstream
MJCF; see CHANGES.md there). As in the Isaac Gym training setup it stands in for
(loongOpen/gymloong, `AzureLoong/gpugym/envs/Azure_Loong/`), only the 12 leg joints move: the 19
waist, arm and head joints are removed when the model is loaded, which welds those links at the zero
pose, and the legs are driven by PD torques computed here at every physics step (so the torques, and
with them the mechanical energy, are exact). Policy rate 50 Hz; actions are joint-position offsets
from the default pose.

Observation (173 per robot, gymloong's layout): 47 current = command 4 (vx, vy, yaw rate, height),
gait phase 1, base angular velocity 3 (base frame), projected gravity 3, last action 12, joint
positions 12 (relative to the default pose), joint velocities 12; then 126 history = the angular
velocity, gravity, action, joint position and joint velocity of the 3 previous policy steps (hist1 =
one step back), grouped by quantity. Base linear velocity is not observed. A team env concatenates
the robots' observations (and actions) in robot order r0, r1, ...

Reward components (per step; a team sums each over its robots and adds `formation`):
  forward_distance   forward: w_forward * dx (base progress along +x this step);
                     stepping: -w_forward * |dx| (drift is penalised; the command is zero).
  velocity_tracking  w_tracking * exp(-((vx - cmd_vx)^2 + vy^2) / 0.25), world-frame base velocity.
  energy             -w_energy * sum_j |tau_j * qdot_j| * dt over the physics steps (joules).
  healthy            w_healthy while the robot has not fallen.
  orientation        -w_orientation * (g_x^2 + g_y^2), projected gravity in the base frame.
  base_height        -w_height * (z - z_home)^2.
  gait               w_gait * fraction of feet whose contact matches the phase schedule
                     (left stance in the first half of the gait period, right in the second).
  action_rate        -w_action_rate * |a_t - a_{t-1}|^2.
  formation (team)   -w_formation * mean_i ((y_i - y_i0)^2 + (x_i - mean x)^2).

Against the sources: MuJoCo Playground's humanoid joysticks (google-deepmind/mujoco_playground,
`mujoco_playground/_src/locomotion/{berkeley_humanoid,g1}/joystick.py`, their MJCF, and the Brax PPO
configs in `mujoco_playground/config/locomotion_params.py`) and gymloong's AzureLoong config. The
term-by-term table, with every figure's file, is docs/azureloong.md. Where this env differs, and
why:
- Timing: 50 Hz like both, on 4 ms physics steps (Playground 2 ms, gymloong 1 ms): half Playground's
  substeps, at which MJX and MuJoCo C still agree (tests/test_azureloong.py).
- Actions: target = default + 0.5 * clip(a, -1, 1), Playground's scale (gymloong 1.0), through
  gymloong's exponential filter. The PD runs here rather than in MuJoCo position actuators
  (Playground) so that the torque and the energy are exact.
- PD gains: 5x gymloong's, so that the zero action stands (`envs.azureloong_model`). As Kp / (M g)
  that is 1.3 m/rad (hip pitch) to 2.6 (knee), against 0.22-0.23 for both Playground humanoids and
  0.26-0.53 for gymloong: the joints follow their targets closely, and noise on the targets costs
  torque and energy (see energy).
- Termination: gymloong's tilt test (|g_x| or |g_y| > 0.7); base below 0.6 m in place of gymloong's
  base-contact and 0.3 m tests, because only the soles collide here and a lower base would put knees
  through the floor. Playground ends an episode only upside down (G1 also on foot-shin contact).
- Rewards are per policy step, not times dt (a common factor; PPO normalises advantages).
  velocity_tracking is Playground's exponential kernel with G1's sigma 0.25 and weight 1, in the
  world frame because the command is along +x. forward_distance and energy are the C2-Net paper's
  two key reward variables; neither source has them (Playground's energy weight is 0 and its torque
  weight 0 or 2.5e-5, gymloong's torque weight 1e-6). w_energy is 0.002 per joule: an untrained Brax
  policy explores with tanh-Gaussian noise of std ~0.7, under which the stiff PD spends ~165 J per
  step (the zero action 0.09 J); at 0.01 per joule that cost a step -1.6, more than healthy and the
  other paying terms bring (+1.3), so the sooner a fall the higher the return; at 0.002 such a step
  nets about +0.5 and staying up pays while the policy still explores. forward_distance (50 per
  metre, i.e. the base speed in m/s each step: 0.8 at the command) is the one term that pays above
  the command speed. healthy stands in for the per-step pay that Playground's humanoids draw from
  yaw-rate tracking (their alive weight is 0) and gymloong from the 0.5 floor of its tracking term;
  with no termination penalty a fall costs the healthy reward still to come (~50 at gamma 0.98).
  orientation -2 is G1's weight, action_rate -0.01 BerkeleyHumanoid's. gait (a contact schedule of
  0.8 s, Playground's lowest gait frequency, 1.25 Hz) stands for Playground's feet_phase and
  feet_air_time and gymloong's no_fly and feet_air_time; base_height (-0.025 at 5 cm) for gymloong's
  height potential. Playground's pose, joint-deviation, foot-slip, joint-limit and angular-velocity
  penalties and gymloong's acceleration and torque-limit penalties are left out, to keep the reward
  variables few and named.
- Starts: the settled zero-action pose with small noise (joints +-0.05 rad, velocities +-0.05, yaw
  +-0.2 rad). Playground scales the joints by U(0.5, 1.5), draws base velocities of +-0.5 and any
  yaw; gymloong draws joints up to +-0.3 rad from the default, roll, pitch and yaw +-pi/10 and base
  velocities of +-0.5. Large start noise trains recovery for hardware; the task here is a gait in
  simulation, from the first step.
- Commands: one fixed command (vx 0.8 m/s; stepping 0) instead of sampled vx, vy and yaw rate: one
  task to learn within the budget. The observation keeps gymloong's 4 command slots.
- Observations: noise-free (Playground and gymloong add uniform noise), without base linear velocity
  (Playground observes it, and its critic sees privileged state), so that they are the simulator's
  state variables that the causal analysis names. gymloong feeds zeros in its last-action and
  gait-phase slots; here they carry the values.
- Domain randomisation and pushes, on in all three sources, are options here, off by default.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import warnings
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
  warnings.simplefilter("ignore")
  from brax.envs.base import PipelineEnv, State
  from brax.base import Motion, Transform
  from brax.io import mjcf as brax_mjcf
  from brax.mjx import pipeline as brax_mjx_pipeline
  from brax.mjx.base import State as MjxState

from envs.base import REWARD_COMPONENTS
from envs.spec import EnvSpec, check_options
from envs.azureloong_model import (  # noqa: F401  (the model's public names, re-exported)
  ASSET,
  DEFAULT_POSE,
  FOOT_GEOMS,
  KD,
  KP,
  LEG_JOINTS,
  LEG_NAMES,
  NUM_CURRENT,
  NUM_HISTORY,
  OBS_PER_ROBOT,
  REWARD_NAMES,
  Layout,
  foot_bottom,
  home_qpos,
  layout,
  load_model,
  robot_prefixes,
  robot_state_names,
  robot_xml,
  team_xml,
  total_mass,
)


@dataclasses.dataclass(frozen=True)
class AzureLoongConfig:
  """Construction options (every field can be overridden through `envs.make(name, **overrides)`).

  Domain randomisation is off by default; a range of None disables that term. Scales are drawn
  uniformly from the ranges at reset, per env: one factor on the sliding friction of all foot-floor
  pairs, one per link on its mass and inertia, one per leg joint on its Kp and Kd. Pushes add a
  random horizontal base velocity of up to `push_velocity` m/s every `push_interval_s` seconds.
  Under Brax's auto-reset the scales drawn at the first reset are kept for the env's lifetime.
  """

  task: str = "forward"  # "forward" or "stepping"
  num_robots: int = 1
  spacing: float = 1.0  # team: lateral distance between robots (m)
  command_vx: float = 0.8  # forward speed command (m/s); stepping uses 0
  action_scale: float = 0.5  # rad of target offset per unit action
  action_filter: float = (
    0.05  # exponential smoothing of targets, per millisecond (gymloong: 0.05 per 1 ms step)
  )
  physics_dt: float = 0.004
  n_substeps: int = 5  # physics steps per policy step: 0.004 x 5 = 20 ms (50 Hz)
  kp_scale: float = 5.0  # x the gymloong Kp (see KP)
  kd_scale: float = 5.0  # x the gymloong Kd
  gait_period: float = 0.8  # s
  episode_length: int = 1000
  settle_s: float = 2.0  # resets start from the pose the zero action settles to after this long
  init_joint_noise: float = 0.05  # rad, uniform
  init_vel_noise: float = 0.05  # rad/s and m/s, uniform
  init_yaw_noise: float = 0.2  # rad, uniform
  max_tilt: float = 0.7  # fallen when |g_x| or |g_y| exceeds this (gymloong)
  min_base_height: float = 0.6  # m; fallen below
  w_forward: float = 50.0
  w_tracking: float = 1.0
  w_energy: float = 0.002  # per joule (see the module docstring)
  w_healthy: float = 1.0
  w_orientation: float = 2.0
  w_height: float = 10.0
  w_gait: float = 0.5
  w_action_rate: float = 0.01
  w_formation: float = 1.0
  friction_range: tuple[float, float] | None = None  # e.g. (0.3, 3.0)
  mass_range: tuple[float, float] | None = None  # e.g. (0.8, 1.2)
  gain_range: tuple[float, float] | None = None  # e.g. (0.7, 1.3)
  push_interval_s: float = 0.0  # 0 disables pushes
  push_velocity: float = 0.5

  def __post_init__(self):
    if self.task not in ("forward", "stepping"):
      raise ValueError(f"task must be 'forward' or 'stepping', not {self.task!r}")
    if self.num_robots < 1:
      raise ValueError("num_robots must be >= 1")
    for name in ("friction_range", "mass_range", "gain_range"):
      r = getattr(self, name)
      if r is not None and (len(r) != 2 or r[0] > r[1]):
        raise ValueError(f"{name} must be (low, high), got {r!r}")


# ----------------------------------------------------------------------------------------------
# Math helpers (batched over robots)


def _quat_rotate_inv(q: jax.Array, v: jax.Array) -> jax.Array:
  """Rotates world vectors v [..., 3] into the frame of unit quaternions q [..., 4] (w, x, y, z)."""
  w, u = q[..., :1], -q[..., 1:]
  t = 2.0 * jnp.cross(u, v)
  return v + w * t + jnp.cross(u, t)


def _quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
  """Hamilton product of quaternions [..., 4] (w, x, y, z)."""
  aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
  bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
  return jnp.stack(
    [
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
    ],
    axis=-1,
  )


# ----------------------------------------------------------------------------------------------
# The env


class AzureLoongEnv(PipelineEnv):
  """N AzureLoong robots (N=1 for the single-robot tasks) on flat ground; a Brax PipelineEnv (MJX)."""

  def __init__(self, config: AzureLoongConfig, name: str):
    model = load_model(config.num_robots, config.spacing)
    model = _copy_model(model)
    model.opt.timestep = config.physics_dt
    with warnings.catch_warnings():
      warnings.simplefilter("ignore")
      sys = brax_mjcf.load_model(model)
    super().__init__(sys, backend="mjx", n_frames=config.n_substeps)
    self.config = config
    self._n = config.num_robots
    self._lay = layout(model, self._n)
    self._dt = config.physics_dt * config.n_substeps
    self._alpha = 1.0 - (1.0 - config.action_filter) ** (config.physics_dt / 0.001)
    self._home = self._settle(home_qpos(model, self._n), config.settle_s)
    self._home_z = self._home[self._lay.base_qadr + 2]
    self._home_y = self._home[self._lay.base_qadr + 1]
    self._cmd_vx = config.command_vx if config.task == "forward" else 0.0
    self._nbody = model.nbody
    self.spec = self._make_spec(name)

  def _settle(self, qpos: np.ndarray, seconds: float) -> np.ndarray:
    """The pose the zero action settles to from `qpos` after `seconds` (MuJoCo C, deterministic).

    Resets start near this equilibrium (knees sagged under the PD, both feet flat), not at the
    nominal joint angles, so an episode does not begin with a drop onto the floor.
    """
    steps = int(round(seconds / self._dt))
    if steps == 0:
      return qpos
    qs, _ = mujoco_rollout(self, qpos, np.zeros(self.sys.nv), np.zeros((steps, self.action_size)))
    settled = qs[-1].copy()
    xy = self._lay.base_qadr[:, None] + np.arange(2)
    settled[xy] = qpos[xy]
    return settled

  # -- spec -------------------------------------------------------------------------------------

  def _make_spec(self, name: str) -> EnvSpec:
    pre = robot_prefixes(self._n)
    state = sum((robot_state_names(p) for p in pre), ())
    action = tuple(f"{p}{j}_target" for p in pre for j in LEG_NAMES)
    rewards = REWARD_NAMES + (("formation",) if self._n > 1 else ())
    cfg = {
      k: (list(v) if isinstance(v, tuple) else v)
      for k, v in dataclasses.asdict(self.config).items()
    }
    return EnvSpec(
      name=name,
      obs_size=len(state),
      action_size=len(action),
      dt=float(self._dt),
      state_names=state,
      action_names=action,
      reward_names=rewards,
      episode_length=self.config.episode_length,
      config=cfg,
    )

  @property
  def observation_size(self) -> int:
    return self._n * OBS_PER_ROBOT

  @property
  def action_size(self) -> int:
    return self._n * 12

  @property
  def settled_qpos(self) -> np.ndarray:
    """The start pose `reset` perturbs: the model's keyframe settled under the PD controller (a copy)."""
    return self._home.copy()

  @property
  def model_layout(self) -> Layout:
    """Each robot's addresses in the model: base, leg joints and actuators, feet, torque limits."""
    return self._lay

  # -- reset ------------------------------------------------------------------------------------

  def reset(self, rng: jax.Array) -> State:
    cfg, lay, n = self.config, self._lay, self._n
    rng, k_q, k_v, k_yaw, k_dr = jax.random.split(rng, 5)
    qpos = jnp.asarray(self._home)
    qpos = qpos.at[lay.leg_qadr].add(
      jax.random.uniform(k_q, (n, 12), minval=-1, maxval=1) * cfg.init_joint_noise
    )
    yaw = jax.random.uniform(k_yaw, (n,), minval=-1, maxval=1) * cfg.init_yaw_noise
    yaw_quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(n), jnp.zeros(n), jnp.sin(yaw / 2)], axis=-1)
    quat_adr = lay.base_qadr[:, None] + jnp.arange(3, 7)
    qpos = qpos.at[quat_adr].set(_quat_mul(yaw_quat, qpos[quat_adr]))
    qvel = jax.random.uniform(k_v, (self.sys.nv,), minval=-1, maxval=1) * cfg.init_vel_noise
    # The joint noise can lift or sink the feet: put the lowest foot corner of each robot on the floor.
    kin = mjx.kinematics(self.sys, mjx.make_data(self.sys).replace(qpos=qpos))
    lift = -jnp.min(self._foot_bottoms(kin), axis=-1)
    qpos = qpos.at[lay.base_qadr + 2].add(lift)
    pipeline_state = self._kinematic_init(qpos, qvel)

    zeros = jnp.zeros((n, 12))
    frame = self._frame(pipeline_state, zeros)
    info = {
      "rng": rng,
      "step": jnp.zeros((), jnp.int32),
      "last_action": zeros,
      "target": jnp.asarray(np.broadcast_to(DEFAULT_POSE, (n, 12))),
      "history": jnp.repeat(frame[:, None], NUM_HISTORY, axis=1),  # [N, 3, 42], hist1 first
      "dr": self._sample_dr(k_dr),
    }
    obs = self._obs(frame, info["history"], jnp.zeros(()))
    comps = jnp.zeros(len(self.spec.reward_names))
    info[REWARD_COMPONENTS] = comps
    metrics = {k: jnp.zeros(()) for k in self.spec.reward_names}
    return State(pipeline_state, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

  def _kinematic_init(self, qpos: jax.Array, qvel: jax.Array):
    """Brax's MJX `pipeline.init` without its `mjx.forward`: positions and velocities only.

    `mjx.step` recomputes everything it uses from qpos/qvel/ctrl (the solver warm start is zero
    either way), so the dynamics are unchanged; skipping collision and the constraint solve here
    halves the compile time of `reset`. Contact and constraint fields of the reset state are empty.
    """
    data = mjx.make_data(self.sys).replace(qpos=qpos, qvel=qvel)
    data = mjx.com_vel(self.sys, mjx.com_pos(self.sys, mjx.kinematics(self.sys, data)))
    x = Transform(pos=data.xpos[1:], rot=data.xquat[1:])
    cvel = Motion(vel=data.cvel[1:, 3:], ang=data.cvel[1:, :3])
    offset = Transform.create(pos=data.xpos[1:] - data.subtree_com[self.sys.body_rootid[1:]])
    args = dict(data.__dict__)
    contact = data._impl.contact if hasattr(data, "_impl") else data.contact
    args["contact"] = brax_mjx_pipeline._reformat_contact(self.sys, contact)
    return MjxState(q=data.qpos, qd=data.qvel, x=x, xd=offset.vmap().do(cvel), **args)

  def _sample_dr(self, rng: jax.Array) -> dict[str, jax.Array]:
    cfg, n = self.config, self._n
    k_f, k_m, k_g = jax.random.split(rng, 3)
    u = lambda k, r, shape: (
      jax.random.uniform(k, shape, minval=r[0], maxval=r[1]) if r is not None else jnp.ones(shape)
    )  # noqa: E731
    return {
      "friction": u(k_f, cfg.friction_range, ()),
      "mass": u(k_m, cfg.mass_range, (self._nbody,)),
      "gain": u(k_g, cfg.gain_range, (n, 12)),
    }

  def _randomised_sys(self, dr: dict[str, jax.Array]):
    cfg, sys = self.config, self.sys
    if cfg.friction_range is not None:
      sys = sys.replace(pair_friction=sys.pair_friction.at[:, :2].multiply(dr["friction"]))
    if cfg.mass_range is not None:
      scale = dr["mass"].at[0].set(1.0)
      sys = sys.replace(
        body_mass=sys.body_mass * scale, body_inertia=sys.body_inertia * scale[:, None]
      )
    return sys

  # -- step -------------------------------------------------------------------------------------

  def step(self, state: State, action: jax.Array) -> State:
    cfg, lay, n = self.config, self._lay, self._n
    info = dict(state.info)
    action = jnp.clip(action, -1.0, 1.0).reshape(n, 12)
    target = jnp.asarray(DEFAULT_POSE) + cfg.action_scale * action
    sys = self._randomised_sys(info["dr"])
    kp = jnp.asarray(KP * cfg.kp_scale) * info["dr"]["gain"]
    kd = jnp.asarray(KD * cfg.kd_scale) * info["dr"]["gain"]
    limit = jnp.asarray(lay.torque_limit)

    ps = state.pipeline_state
    # A state at time 0 has just been reset, possibly by Brax's AutoResetWrapper, which restores only
    # pipeline_state and obs: restart the episode's own memory (filter, last action, history, clock).
    fresh = ps.time == 0
    zeros = jnp.zeros((n, 12))
    frame0 = self._frame(ps, zeros)
    info["target"] = jnp.where(
      fresh, jnp.asarray(np.broadcast_to(DEFAULT_POSE, (n, 12))), info["target"]
    )
    info["last_action"] = jnp.where(fresh, zeros, info["last_action"])
    info["history"] = jnp.where(
      fresh, jnp.repeat(frame0[:, None], NUM_HISTORY, axis=1), info["history"]
    )
    info["step"] = jnp.where(fresh, 0, info["step"])
    rng = info["rng"]
    if cfg.push_interval_s > 0:
      rng, k_push = jax.random.split(rng)
      every = max(1, round(cfg.push_interval_s / self._dt))
      push = jax.random.uniform(k_push, (n, 2), minval=-1, maxval=1) * cfg.push_velocity
      push = push * ((info["step"] + 1) % every == 0)
      ps = ps.replace(qvel=ps.qvel.at[lay.base_dadr[:, None] + jnp.arange(2)].add(push))

    x_before = ps.qpos[lay.base_qadr]  # base x of each robot

    def substep(carry, _):
      ps, filt, energy = carry
      filt = filt + self._alpha * (target - filt)
      tau = jnp.clip(
        kp * (filt - ps.qpos[lay.leg_qadr]) - kd * ps.qvel[lay.leg_dadr], -limit, limit
      )
      ctrl = jnp.zeros(sys.nu).at[lay.leg_ctrl].set(tau)
      ps = self._pipeline.step(sys, ps, ctrl, self._debug)
      energy = energy + jnp.sum(jnp.abs(tau * ps.qvel[lay.leg_dadr]), axis=-1) * cfg.physics_dt
      return (ps, filt, energy), None

    (ps, filt, energy), _ = jax.lax.scan(
      substep, (ps, info["target"], jnp.zeros(n)), (), cfg.n_substeps
    )

    frame = self._frame(ps, action)
    phase = jnp.mod((info["step"] + 1) * self._dt / cfg.gait_period, 1.0)
    obs = self._obs(frame, info["history"], phase)
    fallen = self._fallen(ps, frame)
    comps = self._rewards(ps, x_before, energy, fallen, action, info["last_action"], phase)

    info.update(
      rng=rng,
      step=info["step"] + 1,
      last_action=action,
      target=filt,
      history=jnp.concatenate([frame[:, None], info["history"][:, :-1]], axis=1),
    )
    info[REWARD_COMPONENTS] = comps
    metrics = {
      **state.metrics,
      **dict(zip(self.spec.reward_names, comps)),
    }  # keep keys wrappers added
    done = jnp.any(fallen).astype(jnp.float32)
    return state.replace(
      pipeline_state=ps, obs=obs, reward=jnp.sum(comps), done=done, metrics=metrics, info=info
    )

  # -- observation pieces ------------------------------------------------------------------------

  def _foot_bottoms(self, ps) -> jax.Array:
    g = self._lay.foot_geom
    return foot_bottom(ps.geom_xpos[g], ps.geom_xmat[g], self.sys.geom_size[g])  # [N, 2]

  def _base(self, ps):
    lay = self._lay
    quat = ps.qpos[lay.base_qadr[:, None] + jnp.arange(3, 7)]
    ang_vel = ps.qvel[
      lay.base_dadr[:, None] + jnp.arange(3, 6)
    ]  # free-joint angular velocity is in the body frame
    gravity = _quat_rotate_inv(quat, jnp.array([0.0, 0.0, -1.0]))
    return quat, ang_vel, gravity

  def _frame(self, ps, last_action: jax.Array) -> jax.Array:
    """One policy step's observed quantities per robot: [N, 42]."""
    _, ang_vel, gravity = self._base(ps)
    q = ps.qpos[self._lay.leg_qadr] - jnp.asarray(DEFAULT_POSE)
    qd = ps.qvel[self._lay.leg_dadr]
    return jnp.concatenate([ang_vel, gravity, last_action, q, qd], axis=-1)

  def _obs(self, frame: jax.Array, history: jax.Array, phase: jax.Array) -> jax.Array:
    n = self._n
    cmd = (
      jnp.broadcast_to(jnp.array([self._cmd_vx, 0.0, 0.0, 0.0]), (n, 4))
      .at[:, 3]
      .set(jnp.asarray(self._home_z))
    )
    cur = jnp.concatenate([cmd, jnp.broadcast_to(phase, (n, 1)), frame], axis=-1)  # [N, 47]
    cuts = np.cumsum([0, 3, 3, 12, 12, 12])
    hist = [
      history[:, :, a:b].reshape(n, -1) for a, b in zip(cuts[:-1], cuts[1:])
    ]  # each [N, 3*k], hist1 first
    return jnp.concatenate([cur] + hist, axis=-1).reshape(-1)

  def _fallen(self, ps, frame: jax.Array) -> jax.Array:
    z = ps.qpos[self._lay.base_qadr + 2]
    tilt = jnp.max(jnp.abs(frame[:, 3:5]), axis=-1) > self.config.max_tilt
    bad = ~jnp.all(jnp.isfinite(ps.qpos)) | ~jnp.all(jnp.isfinite(ps.qvel))
    return tilt | (z < self.config.min_base_height) | bad

  def _rewards(self, ps, x_before, energy, fallen, action, last_action, phase) -> jax.Array:
    cfg, lay = self.config, self._lay
    pos = ps.qpos[lay.base_qadr[:, None] + jnp.arange(3)]
    vel = ps.qvel[lay.base_dadr[:, None] + jnp.arange(3)]
    dx = pos[:, 0] - x_before
    progress = dx if cfg.task == "forward" else -jnp.abs(dx)
    _, _, gravity = self._base(ps)
    contact = self._foot_bottoms(ps) < 0.01
    stance = jnp.stack([phase < 0.5, phase >= 0.5])
    per_robot = jnp.stack(
      [
        cfg.w_forward * progress,
        cfg.w_tracking * jnp.exp(-((vel[:, 0] - self._cmd_vx) ** 2 + vel[:, 1] ** 2) / 0.25),
        -cfg.w_energy * energy,
        cfg.w_healthy * (1.0 - fallen),
        -cfg.w_orientation * jnp.sum(gravity[:, :2] ** 2, axis=-1),
        -cfg.w_height * (pos[:, 2] - jnp.asarray(self._home_z)) ** 2,
        cfg.w_gait * jnp.mean(contact == stance[None], axis=-1),
        -cfg.w_action_rate * jnp.sum((action - last_action) ** 2, axis=-1),
      ],
      axis=-1,
    )  # [N, K]
    comps = jnp.sum(per_robot, axis=0)
    if self._n > 1:
      formation = (pos[:, 1] - jnp.asarray(self._home_y)) ** 2 + (
        pos[:, 0] - jnp.mean(pos[:, 0])
      ) ** 2
      comps = jnp.concatenate([comps, -cfg.w_formation * jnp.mean(formation)[None]])
    return comps.astype(jnp.float32)


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
  import copy

  return copy.copy(model)


# ----------------------------------------------------------------------------------------------
# A MuJoCo C reference of the same controller (MJX-vs-C checks, policy rollouts, rendering)


def fallen(env: AzureLoongEnv, qpos: np.ndarray) -> bool:
  """The env's termination test on a host-side qpos: any robot tilted past max_tilt or too low."""
  lay, cfg = env._lay, env.config
  for adr in lay.base_qadr:
    w, x, y, z = qpos[adr + 3 : adr + 7]
    g_x, g_y = (
      2 * (w * y - x * z),
      -2 * (w * x + y * z),
    )  # projected gravity (of -z) in the base frame
    if (
      max(abs(g_x), abs(g_y)) > cfg.max_tilt
      or qpos[adr + 2] < cfg.min_base_height
      or not np.isfinite(qpos).all()
    ):
      return True
  return False


def _initial_target(env: AzureLoongEnv, target: np.ndarray | None) -> np.ndarray:
  """The target filter's state at an episode's start: the default pose (as `reset`), or `target`."""
  if target is None:
    return np.broadcast_to(DEFAULT_POSE, (env._n, 12)).copy()
  return np.array(target)


def _mujoco_policy_step(
  env: AzureLoongEnv, data: mujoco.MjData, filt: np.ndarray, action: np.ndarray
) -> np.ndarray:
  """One policy step of the env's controller in MuJoCo C: the action's targets through the filter
  and the PD torques at each of the `n_substeps` physics steps (`mj_step`), as `step` does in MJX.
  Updates `data` in place and returns the filter's new state."""
  cfg, lay = env.config, env._lay
  model = env.sys.mj_model
  tgt = DEFAULT_POSE + cfg.action_scale * np.clip(action, -1, 1).reshape(env._n, 12)
  for _ in range(cfg.n_substeps):
    filt = filt + env._alpha * (tgt - filt)
    tau = np.clip(
      KP * cfg.kp_scale * (filt - data.qpos[lay.leg_qadr])
      - KD * cfg.kd_scale * data.qvel[lay.leg_dadr],
      -lay.torque_limit,
      lay.torque_limit,
    )
    data.ctrl[lay.leg_ctrl] = tau
    mujoco.mj_step(model, data)
  return filt


def _mujoco_data(env: AzureLoongEnv, qpos: np.ndarray, qvel: np.ndarray) -> mujoco.MjData:
  data = mujoco.MjData(env.sys.mj_model)
  data.qpos[:], data.qvel[:] = qpos, qvel
  mujoco.mj_forward(env.sys.mj_model, data)
  return data


def mujoco_rollout(
  env: AzureLoongEnv,
  qpos: np.ndarray,
  qvel: np.ndarray,
  actions: np.ndarray,
  target: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
  """Steps MuJoCo C with the env's PD controller from (qpos, qvel) through `actions` [T, N*12].

  Returns qpos [T+1, nq] and qvel [T+1, nv]. Domain randomisation and pushes are not applied.
  """
  data = _mujoco_data(env, qpos, qvel)
  filt = _initial_target(env, target)
  qs, vs = [data.qpos.copy()], [data.qvel.copy()]
  for a in np.asarray(actions):
    filt = _mujoco_policy_step(env, data, filt, a)
    qs.append(data.qpos.copy())
    vs.append(data.qvel.copy())
  return np.stack(qs), np.stack(vs)


class MujocoPolicyRollout(NamedTuple):
  """A closed-loop MuJoCo C episode (`mujoco_policy_rollout`); T is the number of steps taken."""

  qpos: np.ndarray  # [T+1, nq], the reset state first
  qvel: np.ndarray  # [T+1, nv]
  actions: np.ndarray  # [T, N*12], clipped to [-1, 1]
  obs: np.ndarray  # [T+1, obs_size], the observation each action was chosen from (and the last)
  fallen: bool  # whether the episode ended by the env's termination test (at step T)


class _HostState(NamedTuple):
  """The two fields of a pipeline state that the env's observation functions read."""

  qpos: jax.Array
  qvel: jax.Array


@functools.lru_cache(maxsize=8)
def _host_observers(env: AzureLoongEnv):
  """Jitted (first, next) observation functions of MuJoCo's qpos/qvel, built from the env's own
  `_frame`, `_obs` and `_fallen` with the bookkeeping of `reset` and `step` (history, gait
  phase)."""
  n = env._n

  def first(qpos, qvel):
    frame = env._frame(_HostState(qpos, qvel), jnp.zeros((n, 12)))
    history = jnp.repeat(frame[:, None], NUM_HISTORY, axis=1)
    return env._obs(frame, history, jnp.zeros(())), history

  def next_(qpos, qvel, action, history, step):
    ps = _HostState(qpos, qvel)
    frame = env._frame(ps, action.reshape(n, 12))
    phase = jnp.mod(step * env._dt / env.config.gait_period, 1.0)
    obs = env._obs(frame, history, phase)
    history = jnp.concatenate([frame[:, None], history[:, :-1]], axis=1)
    return obs, history, jnp.any(env._fallen(ps, frame))

  return jax.jit(first), jax.jit(next_)


def mujoco_policy_rollout(
  env: AzureLoongEnv,
  policy_fn: Callable[[jax.Array], jax.Array],
  qpos: np.ndarray,
  qvel: np.ndarray,
  steps: int,
) -> MujocoPolicyRollout:
  """Runs `policy_fn` (obs [obs_size] -> action [N*12]) closed loop in MuJoCo C from (qpos, qvel).

  Each policy step builds the observation from MuJoCo's qpos/qvel with the MJX env's own functions
  (frame, gait phase, last action, NUM_HISTORY frames of history, as `reset` and `step` keep them),
  then applies the env's target filter and PD torques at every physics step (`mj_step`, as
  `mujoco_rollout`). No MJX physics is involved. The episode stops after `steps` steps or at the
  env's termination test. Domain randomisation and pushes are not applied.
  """
  first, next_ = _host_observers(env)
  data = _mujoco_data(env, qpos, qvel)
  filt = _initial_target(env, None)
  obs, history = first(data.qpos, data.qvel)
  qs, vs, acts, obss = [data.qpos.copy()], [data.qvel.copy()], [], [np.asarray(obs)]
  fell = False
  for t in range(steps):
    action = np.clip(np.asarray(policy_fn(obs), np.float64), -1.0, 1.0)
    filt = _mujoco_policy_step(env, data, filt, action)
    obs, history, fell = next_(data.qpos, data.qvel, action.astype(np.float32), history, t + 1)
    qs.append(data.qpos.copy())
    vs.append(data.qvel.copy())
    acts.append(action)
    obss.append(np.asarray(obs))
    if bool(fell):
      break
  return MujocoPolicyRollout(
    np.stack(qs),
    np.stack(vs),
    np.asarray(acts).reshape(-1, env.action_size),
    np.stack(obss),
    bool(fell),
  )


# ----------------------------------------------------------------------------------------------
# Registry factories


def _build(name: str, fixed: dict[str, Any], overrides: dict[str, Any]) -> AzureLoongEnv:
  allowed = {f.name for f in dataclasses.fields(AzureLoongConfig)} - set(fixed)
  check_options(name, overrides, allowed)
  kwargs = {**overrides, **fixed}
  for key in ("friction_range", "mass_range", "gain_range"):
    if kwargs.get(key) is not None:
      kwargs[key] = tuple(float(v) for v in kwargs[key])
  return AzureLoongEnv(AzureLoongConfig(**kwargs), name)


def make_azureloong_forward(**overrides) -> AzureLoongEnv:
  """Walk forward at `command_vx` (default 0.8 m/s)."""
  return _build("azureloong_forward", {"task": "forward", "num_robots": 1}, overrides)


def make_azureloong_stepping(**overrides) -> AzureLoongEnv:
  """Step in place: zero velocity command, drift penalised, gait contact schedule rewarded."""
  return _build("azureloong_stepping", {"task": "stepping", "num_robots": 1}, overrides)


def make_azureloong_team(**overrides) -> AzureLoongEnv:
  """`num_robots` robots (default 2) side by side walk forward together keeping their formation."""
  overrides = {"num_robots": 2, **overrides}
  return _build("azureloong_team", {"task": "forward"}, overrides)
