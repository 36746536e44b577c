"""Imports MJX without its start-up notice about the optional Warp backend.

`mujoco.mjx` prints "Failed to import warp: ..." (and the same for mujoco_warp) to stdout on every
import where NVIDIA Warp is not installed; the project never uses the Warp backend, so the notice
is noise in every command's output and log. Anything else printed during the import is passed on.
"""

from __future__ import annotations

import contextlib
import io
import sys

_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx_quietly() -> None:
  if "mujoco.mjx" in sys.modules:
    return
  captured = io.StringIO()
  with contextlib.redirect_stdout(captured):
    import mujoco.mjx  # noqa: F401
  for line in captured.getvalue().splitlines():
    if not line.startswith(_NOTICES):
      print(line)
