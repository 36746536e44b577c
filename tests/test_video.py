"""`c2net video` on a copy of the frozen hopper run (tests/data/hopper-ppo-sb3): both arms start from one state, their halves
are identical there and differ once the corrected actions have moved the corrected hopper; MP4 and
GIF are written and read back; a missing OpenGL backend or writer is a one-line error. Rendering
tests skip when no offscreen OpenGL backend (EGL or OSMesa) works here."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from c2net_jax.report.video import render, episode as video
from c2net_jax import storage

pytestmark = pytest.mark.mjx  # MJX programs: XLA's optimisations on (see conftest)
REPO = Path(__file__).resolve().parents[1]
RUN = REPO / "tests" / "data" / "hopper-ppo-sb3"  # a frozen run (its README.md)
CONFIG = video.VideoConfig(steps=40, stride=4, width=96, height=72, fps=10)


def copy_run(dst: Path) -> Path:
  """The frozen hopper run copied to `dst`, its policy path made absolute."""
  shutil.copytree(RUN, dst, ignore=shutil.ignore_patterns("sweep.json"))
  summary = storage.read_json(dst / "summary.json")
  summary["config"]["policy"] = str(REPO / summary["config"]["policy"])
  storage.write_json(dst / "summary.json", summary)
  return dst


@pytest.fixture(scope="module")
def run_copy(tmp_path_factory):
  return copy_run(tmp_path_factory.mktemp("video") / "run")


def gl_or_skip() -> str:
  try:
    return video.gl_backend()
  except ValueError as e:
    pytest.skip(f"no offscreen OpenGL backend here: {e}")


def test_cli_writes_mp4_gif_and_json(run_copy, capsys):
  gl_or_skip()
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  out = run_copy / "video"
  argv = ["video", "--run", str(run_copy), "--steps", "40", "--stride", "4", "--fps", "10"]
  assert run_app(app, argv + ["--width", "96", "--height", "72", "--out", str(out)]) == 0
  rec = json.loads((out / "episode0.json").read_text())
  assert rec["files"] == {"mp4": "episode0.mp4", "gif": "episode0.gif"}
  assert rec["frames"] == 11 and rec["frame_steps"][-1] == 40
  assert (rec["correction"]["lam"], rec["correction"]["tau"]) == (0.25, 2.0)
  assert rec["max_action_difference"] > 0.0
  from PIL import Image, ImageSequence

  gif = Image.open(out / "episode0.gif")
  assert sum(1 for _ in ImageSequence.Iterator(gif)) == 11
  assert gif.size == tuple(rec["size"]) and rec["size"][0] >= 2 * 96
  import imageio.v2 as imageio

  reader = imageio.get_reader(str(out / "episode0.mp4"))
  frames = [f for f in reader]
  reader.close()
  assert len(frames) == 11 and frames[0].shape[:2] == (rec["size"][1], rec["size"][0])
  printed = capsys.readouterr().out
  assert "hopper episode 0" in printed and "ms per frame" in printed


def test_halves_equal_at_the_shared_start_and_differ_once_the_policies_diverge(run_copy):
  backend = gl_or_skip()
  r = video.rollout_run(run_copy, CONFIG)
  traj = r.traj
  np.testing.assert_array_equal(traj["qpos"][0, 0], traj["qpos"][1, 0])  # one initial state
  # The corrected arm's actions differ from the uncorrected one's from the first step on.
  assert np.abs(traj["action"][1, 0] - traj["raw"][1, 0]).max() > 1e-3
  np.testing.assert_array_equal(traj["action"][0], traj["raw"][0])  # lambda = 0: the policy
  steps = video.frame_steps(CONFIG.steps, 4)
  model = r.env.sys.mj_model
  with video.OffscreenRenderer(model, CONFIG.width, CONFIG.height, "track", backend) as rend:
    images = video.render_arms(rend, traj, steps)
    again = video.render_arms(rend, traj, steps[-1:])
  np.testing.assert_array_equal(images[:, -1], again[:, 0])  # rendering is deterministic
  np.testing.assert_array_equal(images[0, 0], images[1, 0])
  pose_gap = [np.abs(traj["qpos"][0, t] - traj["qpos"][1, t]).max() for t in steps]
  pixel_gap = [np.abs(images[0, f].astype(int) - images[1, f]).max() for f in range(len(steps))]
  assert pose_gap[0] == 0.0 and pixel_gap[0] == 0
  for f in range(1, len(steps)):  # after the first corrected action, poses and pictures differ
    assert pose_gap[f] > 0.0 and pixel_gap[f] > 0, (f, pose_gap, pixel_gap)
  assert images[0, -1].std() > 5  # a scene, not a blank image
  frames, info = video.render_pair(model, traj, r.correction, CONFIG, r.env.spec.dt, backend)
  h, w = frames[0].shape[:2]
  assert w % 2 == 0 and h % 2 == 0 and w >= 2 * CONFIG.width and h > CONFIG.height
  assert info["stride"] == 4 and info["frames"] == len(steps)


def test_gl_and_writer_errors_are_one_line(monkeypatch, run_copy):
  monkeypatch.setenv("MUJOCO_GL", "glfw")
  with pytest.raises(ValueError, match="MUJOCO_GL=egl or MUJOCO_GL=osmesa"):
    video.gl_backend()
  monkeypatch.delenv("MUJOCO_GL")
  monkeypatch.setattr(render, "probe_backend", lambda backend: f"no {backend} library")
  monkeypatch.delitem(__import__("sys").modules, "OpenGL", raising=False)
  with pytest.raises(ValueError) as e:
    video.gl_backend()
  msg = str(e.value)
  assert "\n" not in msg and "MUJOCO_GL=egl failed" in msg and "MUJOCO_GL=osmesa failed" in msg
  assert "libegl1" in msg and "libosmesa6" in msg
  monkeypatch.setitem(__import__("sys").modules, "imageio_ffmpeg", None)
  with pytest.raises(ValueError, match=r"pip install -e '\.\[video\]'"):
    video.check_writers(("mp4",))
  video.check_writers(("gif",))
  with pytest.raises(ValueError, match="formats"):
    video.VideoConfig(formats=("avi",))
  with pytest.raises(ValueError, match="steps"):
    video.VideoConfig(steps=0)


def test_cli_refuses_bad_input(tmp_path, capsys):
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  assert run_app(app, ["video", "--run", str(tmp_path)]) == 2
  assert "no summary.json" in capsys.readouterr().err
  assert run_app(app, ["video", "--run", str(RUN), "--formats", "avi"]) == 2
  err = capsys.readouterr().err
  assert err.startswith("c2net: error:") and "formats" in err and err.count("\n") == 1
