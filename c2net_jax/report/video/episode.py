"""Videos of a corrected policy beside the uncorrected one, from a finished pipeline run.

Both policies start from the same initial state (the reset key of episode E: as `c2net explain`,
`fold_in(PRNGKey(seed), E)`) and get the same per-step policy keys, so the two halves of every frame
differ only by the correction. The correction is the one the run reported on held-out seeds
(summary.json `heldout_arm`: lambda, tau) with the rollout options of its `config.eval` (weighting,
mode, reward, variant); in mode "precomputed" W is the NCM's `precomputed_weights`, in mode "state"
W(s) @ m is computed exactly at every step (a run's distilled head or `state_refresh` is not used).

The rollout is the MJX env's own `reset`/`step`, jitted once (one `lax.scan` over both arms). Frames
are drawn on the host: each recorded qpos/qvel is copied into a `mujoco.MjData` of the env's MuJoCo
model, `mj_forward`, and rendered offscreen from the model's tracking camera. An arm that terminates
(falls) holds its last pose for the rest of the video.

The offscreen OpenGL backend (MUJOCO_GL=egl, the default, or osmesa) and the renderer are
`c2net_jax.report.video.render`'s; the MP4 and GIF files are written by `c2net_jax.report.video.writers`.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c2net_jax.report.video.render import OffscreenRenderer, compose, gl_backend
from c2net_jax.report.video.writers import FORMATS, check_writers, write_gif, write_mp4


@dataclasses.dataclass(frozen=True)
class VideoConfig:
  """What to roll out and how to draw it.

  `steps` env steps are rolled out; every `stride`-th step becomes a frame (None: the stride that
  plays the episode in real time at `fps`, at least 1). `width` x `height` is the size of each half.
  """

  episode: int = 0
  steps: int = 300
  seed: int = 0
  fps: int = 30
  stride: int | None = None
  width: int = 320
  height: int = 240
  camera: str = "track"
  formats: tuple[str, ...] = FORMATS

  def __post_init__(self):
    for name, low in (("episode", 0), ("seed", 0), ("steps", 1), ("fps", 1), ("width", 16)):
      value = getattr(self, name)
      if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"video {name} must be an integer >= {low}, got {value!r}")
    h = self.height
    if isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 16:
      raise ValueError(f"video height must be an integer >= 16, got {h!r}")
    if self.stride is not None and (
      isinstance(self.stride, bool)
      or not isinstance(self.stride, (int, np.integer))
      or self.stride < 1
    ):
      raise ValueError(f"video stride must be an integer >= 1 (or None), got {self.stride!r}")
    bad = [f for f in self.formats if f not in FORMATS]
    if bad or not self.formats:
      raise ValueError(f"video formats must be among {', '.join(FORMATS)}, got {self.formats!r}")

  def frame_stride(self, dt: float) -> int:
    return self.stride or max(1, round(1.0 / (self.fps * dt)))


@dataclasses.dataclass(frozen=True)
class Correction:
  """The correction a run reported: (lambda, tau), the rollout options and W [A, R]."""

  lam: float
  tau: float
  mode: str
  weighting: str
  reward: Any
  variant: str
  additive_scale: float
  W: np.ndarray

  @property
  def label(self) -> str:
    return f"corrected lambda={self.lam:g}, tau={self.tau:g}"


def run_correction(summary: dict[str, Any]) -> Correction:
  """The `Correction` of a finished run's summary.json (its held-out arm and eval options)."""
  ev, arm = summary["config"]["eval"], summary["heldout_arm"]
  return Correction(
    lam=float(arm["lam"]),
    tau=float(arm["tau"]),
    mode=ev["mode"],
    weighting=ev["weighting"],
    reward=ev["reward"],
    variant=ev.get("variant", "gain"),
    additive_scale=float(ev.get("additive_scale", 0.1)),
    W=np.asarray(summary["precomputed_weights"]["W"], np.float32),
  )


# --- rollout ---


def make_rollout(env, policy_fn, correction: Correction, steps: int, weight_vector_fn=None):
  """Jitted f(policy_params, ncm_params, key) -> per-arm trajectories of `steps` steps.

  Arm 0 is the uncorrected policy, arm 1 the corrected one; both start from `env.reset` of the
  episode's reset key and share every step's policy key. Returns host-ready arrays: qpos [2, T+1, nq],
  qvel [2, T+1, nv], raw and applied actions [2, T, A], reward [2, T], alive [2, T+1] (False from
  the step after a termination on)."""
  import jax
  import jax.numpy as jnp

  from c2net_jax.evaluate import correct as correct_lib

  spec = env.spec
  if correction.mode not in ("precomputed", "state"):
    raise ValueError(f"video: unsupported correction mode {correction.mode!r}")
  if correction.mode == "state" and weight_vector_fn is None:
    raise ValueError("video: mode 'state' needs the NCM's weight_vector_fn")
  mix = jnp.asarray(correct_lib.reward_mix(spec, correction.reward))
  W = jnp.asarray(correction.W, jnp.float32)
  lams = jnp.asarray([0.0, correction.lam], jnp.float32)

  def act(policy_params, ncm_params, lam, obs, key):
    raw = policy_fn(policy_params, obs, key)
    vector = weight_vector_fn(ncm_params, obs, mix) if correction.mode == "state" else W @ mix
    c = correct_lib.orient_weight_vector(vector, raw, correction.weighting)
    action = correct_lib.correct_action(
      raw,
      c,
      lam,
      correction.tau,
      spec.action_low,
      spec.action_high,
      correction.variant,
      correction.additive_scale,
    )
    return jnp.where(lam > 0, action, raw), raw

  def rollout(policy_params, ncm_params, key):
    reset_key, policy_key = jax.random.split(key)
    state0 = env.reset(reset_key)
    states = jax.tree.map(lambda x: jnp.stack([x, x]), state0)

    def step(carry, k):
      states, alive = carry
      action, raw = jax.vmap(act, in_axes=(None, None, 0, 0, None))(
        policy_params, ncm_params, lams, states.obs, k
      )
      nxt = jax.vmap(env.step)(states, action)
      reward = jnp.where(alive, nxt.reward, 0.0)
      alive_next = alive & (nxt.done < 0.5)
      ps = nxt.pipeline_state
      return (nxt, alive_next), (ps.qpos, ps.qvel, raw, action, reward, alive_next)

    keys = jax.random.split(policy_key, steps)
    _, (qpos, qvel, raw, action, reward, alive) = jax.lax.scan(
      step, (states, jnp.ones(2, bool)), keys
    )
    ps0 = state0.pipeline_state
    first = lambda x0, xs: jnp.concatenate(  # noqa: E731
      [jnp.stack([x0, x0])[:, None], jnp.swapaxes(xs, 0, 1)], axis=1
    )
    return dict(
      qpos=first(ps0.qpos, qpos),
      qvel=first(ps0.qvel, qvel),
      raw=jnp.swapaxes(raw, 0, 1),
      action=jnp.swapaxes(action, 0, 1),
      reward=jnp.swapaxes(reward, 0, 1),
      alive=first(jnp.asarray(True), alive),
    )

  return jax.jit(rollout)


def episode_key(seed: int, episode: int):
  """The key of episode `episode` (split into its reset and policy keys as `explain.state_at`)."""
  import jax

  return jax.random.fold_in(jax.random.PRNGKey(seed), episode)


def fall_step(alive: np.ndarray) -> int | None:
  """The step at which an arm terminated (alive [T+1] goes False after it), or None."""
  dead = np.flatnonzero(~np.asarray(alive, bool))
  return int(dead[0]) if dead.size else None


# --- frames ---


def frame_steps(num_steps: int, stride: int) -> list[int]:
  """The steps shown: 0, stride, 2 stride, ... <= num_steps."""
  return list(range(0, num_steps + 1, stride))


def render_arms(renderer: OffscreenRenderer, traj: dict[str, np.ndarray], steps: Sequence[int]):
  """[2, F, H, W, 3] renders of both arms at `steps` (a fallen arm holds its pose at the fall)."""
  falls = [fall_step(traj["alive"][k]) for k in range(2)]
  out = np.empty((2, len(steps), renderer.height, renderer.width, 3), np.uint8)
  for f, t in enumerate(steps):
    for k in range(2):
      shown = t if falls[k] is None else min(t, falls[k])
      out[k, f] = renderer.render(traj["qpos"][k, shown], traj["qvel"][k, shown])
  return out


def render_pair(
  model,
  traj: dict[str, np.ndarray],
  correction: Correction,
  config: VideoConfig,
  dt: float,
  backend: str,
) -> tuple[list[np.ndarray], dict[str, Any]]:
  """The side-by-side frames of a `make_rollout` trajectory and what they show (frame steps, fall
  steps, returns, the render time per frame)."""
  stride = config.frame_stride(dt)
  steps = frame_steps(traj["reward"].shape[1], stride)
  falls = [fall_step(traj["alive"][k]) for k in range(2)]
  titles = ("uncorrected", correction.label)
  t0 = time.perf_counter()
  with OffscreenRenderer(model, config.width, config.height, config.camera, backend) as r:
    images = render_arms(r, traj, steps)
    camera = r.camera
  render_s = time.perf_counter() - t0
  frames = []
  for f, t in enumerate(steps):
    captions = []
    for k in range(2):
      ret = float(traj["reward"][k, :t].sum())
      fell = f"  fell at step {falls[k]}" if falls[k] is not None and t >= falls[k] else ""
      captions.append(f"step {t}  return {ret:.1f}{fell}")
    frames.append(compose(images[0, f], images[1, f], titles, captions))
  info = {
    "frames": len(frames),
    "frame_steps": steps,
    "stride": stride,
    "camera": camera,
    "gl_backend": backend,
    "render_s": render_s,
    "render_s_per_frame": render_s / max(len(frames), 1),
    "fall_step": {"uncorrected": falls[0], "corrected": falls[1]},
    "return": {
      "uncorrected": float(traj["reward"][0].sum()),
      "corrected": float(traj["reward"][1].sum()),
    },
  }
  return frames, info


# --- a run ---


@dataclasses.dataclass(frozen=True)
class RunRollout:
  """A run's two arms rolled out (`rollout_run`): the env, the correction and host trajectories."""

  env: Any
  correction: Correction
  policy_mode: str
  traj: dict[str, np.ndarray]
  rollout_s: float


def _policy_dir(run) -> Path:
  policy_dir = run.policy()
  if not ((policy_dir / "spec.json").is_file() or policy_dir.is_file()):  # a run, or a Brax file
    raise ValueError(
      f"the run's policy {policy_dir} (summary.json config.policy) is not a train run here"
      + (
        "; a relative path is read from the current directory"
        if not policy_dir.is_absolute()
        else ""
      )
    )
  return policy_dir


def rollout_run(run_dir: str | Path, config: VideoConfig = VideoConfig()) -> RunRollout:
  """Both arms of a finished pipeline run over `config.steps` steps of episode `config.episode`."""
  import jax

  import envs
  from c2net_jax.run_dir import RunDir
  from c2net_jax.training.policy import load_policy

  run = RunDir(run_dir)
  summary = run.summary()
  correction = run_correction(summary)
  policy_dir = _policy_dir(run)
  env = envs.make(summary["config"]["env"])
  policy_mode = summary["config"]["eval"].get("policy_mode", "deterministic")
  policy_fn, params, _ = load_policy(policy_dir, expect_spec=env.spec, policy_mode=policy_mode)
  weight_vector_fn, ncm_params = None, None
  if correction.mode == "state":
    from c2net_jax.ncm import FittedNCM

    from c2net_jax import identity

    fitted = FittedNCM.load(run.ncm())
    identity.check(
      str(run.ncm()), fitted.identity, f"the run {run.root}", identity.of_spec(env.spec)
    )
    weight_vector_fn, ncm_params = fitted.weight_vector_fn, fitted.params
  t0 = time.perf_counter()
  rollout = make_rollout(env, policy_fn, correction, config.steps, weight_vector_fn)
  traj = jax.device_get(rollout(params, ncm_params, episode_key(config.seed, config.episode)))
  return RunRollout(
    env=env,
    correction=correction,
    policy_mode=policy_mode,
    traj={k: np.asarray(v) for k, v in traj.items()},
    rollout_s=time.perf_counter() - t0,
  )


def check_renderable(env_name: str) -> None:
  """ValueError unless env `env_name` has a MuJoCo model to draw (the MJX envs; not causal_chain)."""
  import envs

  if getattr(getattr(envs.make(env_name), "sys", None), "mj_model", None) is None:
    raise ValueError(
      f"video: {env_name} has no MuJoCo model to draw; videos are of the MJX envs (hopper, "
      "walker2d, humanoid, azureloong_*)"
    )


def make_video(
  run_dir: str | Path, out: str | Path | None = None, config: VideoConfig = VideoConfig()
) -> dict[str, Any]:
  """Rolls out both policies of a finished pipeline run and writes OUT/episodeE.{mp4,gif,json}
  (OUT defaults to RUN/video); returns what the JSON records (files, returns, fall steps, timings)."""
  from c2net_jax import storage
  from c2net_jax.run_dir import RunDir

  run = RunDir(run_dir)
  run_correction(run.summary())  # a run without its reported arm fails before any work
  check_renderable(run.summary()["config"]["env"])
  _policy_dir(run)
  check_writers(config.formats)
  backend = gl_backend()  # before any work: a missing GL library is a one-line error
  out = Path(out) if out is not None else run.root / "video"
  r = rollout_run(run_dir, config)
  env, traj, correction = r.env, r.traj, r.correction
  frames, info = render_pair(env.sys.mj_model, traj, correction, config, env.spec.dt, backend)
  stem = f"episode{config.episode}"
  files = {}
  t0 = time.perf_counter()
  if "mp4" in config.formats:
    files["mp4"] = write_mp4(frames, out / f"{stem}.mp4", config.fps).name
  if "gif" in config.formats:
    files["gif"] = write_gif(frames, out / f"{stem}.gif", config.fps).name
  write_s = time.perf_counter() - t0
  record = {
    "run": str(run.root),
    "env": env.spec.name,
    "episode": config.episode,
    "seed": config.seed,
    "steps": config.steps,
    "fps": config.fps,
    "size": [int(frames[0].shape[1]), int(frames[0].shape[0])],
    "correction": {
      "lam": correction.lam,
      "tau": correction.tau,
      "mode": correction.mode,
      "weighting": correction.weighting,
      "reward": correction.reward,
      "variant": correction.variant,
    },
    "policy_mode": r.policy_mode,
    "max_action_difference": max_action_difference(traj),
    **info,
    "rollout_s": r.rollout_s,
    "write_s": write_s,
    "files": files,
  }
  storage.write_json(out / f"{stem}.json", record)
  return record


def max_action_difference(traj: dict[str, np.ndarray]) -> float:
  """The largest |corrected - uncorrected| action over the steps where both arms act."""
  live = traj["alive"][:, :-1].all(0)
  diff = np.abs(traj["action"][1] - traj["action"][0])[live]
  return float(diff.max()) if diff.size else 0.0
