"""Offscreen rendering of a MuJoCo model: the OpenGL backend, RGB images of poses, labelled frames.

Offscreen OpenGL: `MUJOCO_GL=egl` (the default) or `MUJOCO_GL=osmesa`. `mujoco.Renderer` takes its
backend from MUJOCO_GL when mujoco is first imported, which happens whenever c2net_jax is imported,
so this module picks the backend itself (`gl_backend`) and renders through MuJoCo's renderer calls
(`mjv_updateScene`, `mjr_render`, `mjr_readPixels`) in a context of that backend. Frames are
composed with Pillow.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Sequence

import numpy as np

GL_BACKENDS = ("egl", "osmesa")
_GL_INSTALL = {
  "egl": "apt-get install -y libegl1 libegl-mesa0",
  "osmesa": "apt-get install -y libosmesa6",
}


def probe_backend(backend: str) -> str | None:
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
    why = probe_backend(backend)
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


# --- labelled frames ---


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
