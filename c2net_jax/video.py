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

Offscreen OpenGL: `MUJOCO_GL=egl` (the default) or `MUJOCO_GL=osmesa`. `mujoco.Renderer` takes its
backend from MUJOCO_GL when mujoco is first imported, which happens whenever c2net_jax is imported,
so this module picks the backend itself (`gl_backend`) and renders through MuJoCo's renderer calls
(`mjv_updateScene`, `mjr_render`, `mjr_readPixels`) in a context of that backend.

MP4 needs imageio and imageio-ffmpeg (the `video` extra: `pip install -e ".[video]"`); the GIF is
written with Pillow.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

GL_BACKENDS = ("egl", "osmesa")
FORMATS = ("mp4", "gif")
_GL_INSTALL = {
  "egl": "apt-get install -y libegl1 libegl-mesa0",
  "osmesa": "apt-get install -y libosmesa6",
}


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

  from c2net_jax import correct as correct_lib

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


# --- offscreen OpenGL ---


def _probe(backend: str) -> str | None:
  """None if an offscreen context of `backend` can be made here (in a fresh interpreter, so this
  process's OpenGL platform stays unchosen), else the reason it cannot."""
  code = (
    f"from mujoco.{backend} import GLContext\nc = GLContext(16, 16)\nc.make_current()\nc.free()\n"
  )
  env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
  env["MUJOCO_GL"] = backend
  try:
    # close_fds=False lets subprocess use posix_spawn: no fork of this (multithreaded) process.
    r = subprocess.run(
      [sys.executable, "-c", code],
      env=env,
      capture_output=True,
      text=True,
      timeout=60,
      close_fds=False,
    )
  except (OSError, subprocess.TimeoutExpired) as e:
    return str(e)
  if r.returncode == 0:
    return None
  text = (r.stderr or r.stdout).split("Exception ignored")[0]  # not a destructor's follow-up error
  lines = [line.strip() for line in text.splitlines() if line.strip()]
  return lines[-1] if lines else f"exit code {r.returncode}"


def _no_gl(failures: dict[str, str]) -> ValueError:
  tried = "; ".join(f"MUJOCO_GL={b} failed ({why})" for b, why in failures.items())
  how = " or ".join(f"MUJOCO_GL={b} ({cmd})" for b, cmd in _GL_INSTALL.items())
  return ValueError(f"no offscreen OpenGL for rendering: {tried}; install one: {how}")


def gl_backend() -> str:
  """The offscreen OpenGL backend to render with: MUJOCO_GL if it is set (egl or osmesa), else the
  first of egl, osmesa that works here. ValueError (one line, naming both and how to install them)
  when none works."""
  requested = os.environ.get("MUJOCO_GL", "").strip().lower()
  if requested and requested not in GL_BACKENDS:
    raise ValueError(
      f"MUJOCO_GL={requested}: offscreen rendering needs MUJOCO_GL=egl or MUJOCO_GL=osmesa"
    )
  platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
  if "OpenGL" in sys.modules and platform in GL_BACKENDS:
    candidates = (platform,)  # this process's OpenGL platform is already chosen
  else:
    candidates = (requested,) if requested else GL_BACKENDS
  failures = {}
  for backend in candidates:
    why = _probe(backend)
    if why is None:
      return backend
    failures[backend] = why
  raise _no_gl(failures)


def _context_class(backend: str):
  if backend == "egl":
    from mujoco.egl import GLContext
  elif backend == "osmesa":
    from mujoco.osmesa import GLContext
  else:
    raise ValueError(f"unknown OpenGL backend {backend!r}; backends: {', '.join(GL_BACKENDS)}")
  return GLContext


class OffscreenRenderer:
  """RGB images of `model` from one camera, offscreen in a context of `backend`.

  `camera`: a camera name of the model ("track"; in a multi-robot model the first robot's
  "r0_track"), else a free camera that tracks body 1. `samples`: multisampling (0: none);
  `shadow_size`: the largest shadow map side."""

  def __init__(
    self,
    model,
    width: int,
    height: int,
    camera: str = "track",
    backend: str = "egl",
    samples: int = 0,
    shadow_size: int = 1024,
  ):
    import copy

    import mujoco

    self._mujoco = mujoco
    model = copy.deepcopy(model)  # the buffer size and quality are set on a copy
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    # Software OpenGL spends most of a frame on multisampling and a 4096^2 shadow map.
    model.vis.quality.offsamples = samples
    model.vis.quality.shadowsize = min(model.vis.quality.shadowsize, shadow_size)
    self.model, self.width, self.height = model, width, height
    try:
      self._gl = _context_class(backend)(width, height)
      self._gl.make_current()
    except Exception as e:  # any failure of the GL library: one line naming the backends
      raise _no_gl({backend: " ".join(str(e).split()) or type(e).__name__}) from None
    self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
    mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
    self._scene = mujoco.MjvScene(model, maxgeom=10000)
    self._option = mujoco.MjvOption()
    self._rect = mujoco.MjrRect(0, 0, width, height)
    self._camera = mujoco.MjvCamera()
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    chosen = next((n for n in (camera, f"r0_{camera}") if n in names), None)
    if chosen is not None:
      self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
      self._camera.fixedcamid = names.index(chosen)
    else:
      self._camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
      self._camera.trackbodyid = 1
      self._camera.distance = 3.0 * float(model.stat.extent)
      self._camera.elevation = -15.0
      self._camera.azimuth = 90.0
    self.camera = chosen or "tracking body 1"
    self._data = mujoco.MjData(model)

  def render(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> np.ndarray:
    """The image [H, W, 3] uint8 of the pose qpos (and velocities qvel)."""
    mj = self._mujoco
    self._gl.make_current()
    self._data.qpos[:] = qpos
    if qvel is not None:
      self._data.qvel[:] = qvel
    mj.mj_forward(self.model, self._data)
    mj.mjv_updateScene(
      self.model,
      self._data,
      self._option,
      None,
      self._camera,
      mj.mjtCatBit.mjCAT_ALL,
      self._scene,
    )
    mj.mjr_render(self._rect, self._scene, self._context)
    out = np.empty((self.height, self.width, 3), np.uint8)
    mj.mjr_readPixels(out, None, self._rect, self._context)
    return np.flipud(out).copy()

  def close(self) -> None:
    if getattr(self, "_gl", None) is not None:
      self._context.free()
      self._gl.free()
      self._gl = None

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


# --- frames ---


def _font(size: int):
  from PIL import ImageFont

  try:
    return ImageFont.load_default(size=size)
  except TypeError:  # Pillow without a scalable default font
    return ImageFont.load_default()


def compose(
  left: np.ndarray, right: np.ndarray, titles: Sequence[str], captions: Sequence[str]
) -> np.ndarray:
  """Two renders side by side, each with its title above and its caption below (even sizes, as
  H.264 needs)."""
  from PIL import Image, ImageDraw

  h, w = left.shape[:2]
  size = max(9, h // 16)
  bar, gap = size + 8, 4
  width = 2 * w + gap + (2 * w + gap) % 2
  height = h + 2 * bar + (h % 2)
  canvas = Image.new("RGB", (width, height), (255, 255, 255))
  draw = ImageDraw.Draw(canvas)
  font = _font(size)
  for k, (img, title, caption) in enumerate(zip((left, right), titles, captions)):
    x = k * (w + gap)
    canvas.paste(Image.fromarray(img), (x, bar))
    draw.text((x + 4, 3), title, fill=(0, 0, 0), font=font)
    draw.text((x + 4, bar + h + 3), caption, fill=(40, 40, 40), font=font)
  return np.asarray(canvas)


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


# --- files ---


def check_writers(formats: Sequence[str]) -> None:
  """ValueError (one line, how to install) when a writer a format needs is missing."""
  if "mp4" in formats:
    try:
      import imageio  # noqa: F401
      import imageio_ffmpeg

      imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
      raise ValueError(
        f"MP4 needs imageio and imageio-ffmpeg ({e}): pip install -e '.[video]' "
        "(or pip install imageio imageio-ffmpeg), or pass --formats gif"
      ) from None
  if "gif" in formats:
    try:
      import PIL  # noqa: F401
    except ImportError:
      raise ValueError("GIF needs Pillow: pip install pillow, or pass --formats mp4") from None


def write_mp4(frames: Sequence[np.ndarray], path: Path, fps: int) -> Path:
  """H.264 MP4 (yuv420p, moov atom first, so a browser plays it as it loads)."""
  import imageio.v2 as imageio

  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
  writer = imageio.get_writer(
    str(tmp),
    format="FFMPEG",
    mode="I",
    fps=fps,
    codec="libx264",
    pixelformat="yuv420p",
    macro_block_size=2,
    ffmpeg_log_level="error",
    ffmpeg_params=["-movflags", "+faststart"],
  )
  try:
    for f in frames:
      writer.append_data(f)
  finally:
    writer.close()
  os.replace(tmp, path)
  return path


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: int) -> Path:
  from PIL import Image

  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
  images = [Image.fromarray(f) for f in frames]
  # GIF delays are in 10 ms units and browsers slow delays under 20 ms down to 100 ms.
  duration = max(20, int(round(100.0 / fps)) * 10)
  images[0].save(
    tmp, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0
  )
  os.replace(tmp, path)
  return path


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
  if not (policy_dir / "spec.json").is_file():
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
  from c2net_jax.pipeline import RunDir
  from c2net_jax.policy import load_policy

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


def make_video(
  run_dir: str | Path, out: str | Path | None = None, config: VideoConfig = VideoConfig()
) -> dict[str, Any]:
  """Rolls out both policies of a finished pipeline run and writes OUT/episodeE.{mp4,gif,json}
  (OUT defaults to RUN/video); returns what the JSON records (files, returns, fall steps, timings)."""
  from c2net_jax import storage
  from c2net_jax.pipeline import RunDir

  run = RunDir(run_dir)
  run_correction(run.summary())  # a run without its reported arm fails before any work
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
