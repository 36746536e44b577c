"""`c2net render`: pictures of an AzureLoong env, standing and under a zero or random policy.

Rendering runs on the host, offscreen (`c2net_jax.report.video.render`: MUJOCO_GL=egl or osmesa, the first that
works when unset; checked before any work, as the output file is). The rollout is the env's MuJoCo C reference
(`envs.azureloong.mujoco_rollout`: the same model and PD controller as the MJX env, which the tests
check agree), so no MJX compile is needed to make a picture.
"""

from __future__ import annotations

from pathlib import Path

import typer


def render_frames(
  env_name: str,
  policy: str,
  steps: int,
  seed: int,
  width: int,
  height: int,
  camera: str = "track",
  backend: str | None = None,
) -> list:
  """RGB frames [H, W, 3] of the settled reset pose followed by `steps` policy steps (one per step).

  An episode ends when a robot falls (the env's termination test); the next starts from a fresh
  randomised reset, so a random-policy strip shows falls and restarts rather than a body sinking
  through the floor (only the feet collide). `backend`: the offscreen OpenGL backend (default:
  `c2net_jax.report.video.render.gl_backend()`).
  """
  import numpy as np

  from c2net_jax.report.video.render import OffscreenRenderer, gl_backend

  import envs
  from envs import azureloong as al

  if policy not in ("zero", "random"):
    raise ValueError(f"--policy must be 'zero' or 'random', not {policy!r}")
  env = envs.make(env_name)
  if not isinstance(env, al.AzureLoongEnv):
    raise ValueError(f"render supports the AzureLoong envs only, not {env_name!r}")
  rng = np.random.default_rng(seed)
  qs = []
  while (
    len(qs) < steps + 1
  ):  # episodes until `steps` are shown; a fallen robot restarts, as in training
    qpos = env.settled_qpos
    qpos[env.model_layout.leg_qadr] += (
      rng.uniform(-1, 1, env.model_layout.leg_qadr.shape) * env.config.init_joint_noise
    )
    n = steps + 1 - len(qs)
    actions = (
      rng.uniform(-1, 1, (n, env.action_size))
      if policy == "random"
      else np.zeros((n, env.action_size))
    )
    episode, _ = al.mujoco_rollout(env, qpos, np.zeros(env.sys.nv), actions)
    fallen = np.nonzero([al.fallen(env, q) for q in episode])[0]
    qs.extend(episode[: fallen[0] + 1] if len(fallen) else episode)
  qs = qs[: steps + 1]
  with OffscreenRenderer(env.sys.mj_model, width, height, camera, backend or gl_backend()) as r:
    return [r.render(q) for q in qs]  # a multi-robot model's camera is its first robot's


SUFFIXES = (".png", ".gif")


def save(frames: list, out: Path, strip_frames: int, fps: int) -> None:
  """A PNG strip of `strip_frames` evenly spaced frames (the first is the standing pose), or a GIF of all."""
  import numpy as np
  from PIL import Image

  import io

  from c2net_jax import storage

  suffix = out.suffix.lower()
  if suffix not in SUFFIXES:
    raise ValueError(f"--out must end in .png or .gif, not {out.name!r}")
  buf = io.BytesIO()
  if suffix == ".png":
    idx = np.linspace(0, len(frames) - 1, max(1, strip_frames)).round().astype(int)
    Image.fromarray(np.concatenate([frames[i] for i in idx], axis=1)).save(buf, format="PNG")
  else:
    images = [Image.fromarray(f) for f in frames]
    images[0].save(
      buf,
      format="GIF",
      save_all=True,
      append_images=images[1:],
      duration=int(1000 / fps),
      loop=0,
    )
  storage.atomic_write_bytes(out, buf.getvalue())


def register(app: typer.Typer) -> None:
  @app.command("render")
  def render_command(
    env: str = typer.Option("azureloong_forward", "--env", help="An AzureLoong env."),
    policy: str = typer.Option(
      "random", "--policy", help="zero (hold the default pose) or random (uniform actions)."
    ),
    steps: int = typer.Option(
      100, "--steps", min=1, help="Policy steps (50 Hz) after the standing frame."
    ),
    out: Path = typer.Option(..., "--out", help="FILE.png (image strip) or FILE.gif."),
    frames: int = typer.Option(6, "--frames", min=1, help="PNG only: frames in the strip."),
    width: int = typer.Option(320, "--width", min=16),
    height: int = typer.Option(400, "--height", min=16),
    fps: int = typer.Option(
      25, "--fps", min=1, help="GIF only: playback rate (the rollout is 50 steps/s)."
    ),
    seed: int = typer.Option(0, "--seed"),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
  ) -> None:
    """Render an AzureLoong env: its standing pose, then a zero- or random-action rollout."""
    from c2net_jax.cli.common import check_int, check_seed
    from c2net_jax.cli.outputs import check_output_file
    from c2net_jax.report.video.render import gl_backend

    check_seed("--seed", seed)
    check_int("--steps", steps)
    check_output_file("--out", out, force, suffixes=SUFFIXES, example="render.png")
    if policy not in ("zero", "random"):
      raise ValueError(f"--policy must be 'zero' or 'random', not {policy!r}")
    backend = gl_backend()  # no offscreen OpenGL here: one line, before any work
    images = render_frames(env, policy, steps, seed, width, height, backend=backend)
    save(images, out, frames, fps)
    print(f"wrote {out} ({len(images)} frames rendered)")
