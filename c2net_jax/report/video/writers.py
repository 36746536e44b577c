"""Video files of RGB frames: H.264 MP4 (imageio and imageio-ffmpeg, the `video` extra:
`pip install -e ".[video]"`) and GIF (Pillow)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

FORMATS = ("mp4", "gif")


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
  """An endlessly looping GIF at `fps` (to the nearest 10 ms frame delay, at least 20 ms)."""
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
