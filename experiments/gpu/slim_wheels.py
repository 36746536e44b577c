"""Drop the parts of downloaded wheels that this library never reads, for size-limited uploads.

  python experiments/gpu/slim_wheels.py WHEEL_DIR

mujoco-mjx's wheel ships its test models (`mujoco/mjx/test_data/`, about 6.5 MB of the wheel's
7 MB; the envs load their own model files), mujoco-core its documentation sources (`mujoco/doc/`,
0.7 MB). Each matching wheel is rewritten in place without those
files, with its RECORD rewritten to match, so `pip install --no-index` installs it as usual. A wheel
that holds none of them is left untouched, so running this twice changes nothing.

`--no-rendering` also deletes the OpenGL wheels (pyopengl, glfw; about 3.3 MB) for hosts that train
and evaluate but never render: mujoco imports its GL backends inside `try` and runs without them.
"""

import argparse
import sys
import zipfile
from pathlib import Path

# (wheel name prefix, path prefix inside the wheel to drop)
DROP = (("mujoco_mjx-", "mujoco/mjx/test_data/"), ("mujoco_core-", "mujoco/doc/"))
# Wheels that only rendering needs (`--no-rendering`).
RENDERING = ("pyopengl-", "glfw-")


def slim(wheel: Path, prefix: str) -> int:
  """Rewrite `wheel` without the members under `prefix`; returns the bytes saved (0: unchanged)."""
  with zipfile.ZipFile(wheel) as src:
    members = src.infolist()
    dropped = {m.filename for m in members if m.filename.startswith(prefix)}
    if not dropped:
      return 0
    tmp = wheel.with_suffix(".slim.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
      for m in members:
        if m.filename in dropped:
          continue
        data = src.read(m)
        if m.filename.endswith(".dist-info/RECORD"):
          lines = data.decode().splitlines(keepends=True)
          data = "".join(ln for ln in lines if ln.split(",", 1)[0] not in dropped).encode()
        dst.writestr(m, data)
  before = wheel.stat().st_size
  tmp.replace(wheel)
  return before - wheel.stat().st_size


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("wheel_dir", type=Path)
  ap.add_argument(
    "--no-rendering",
    action="store_true",
    help="also delete the OpenGL wheels (no video on that host)",
  )
  args = ap.parse_args(argv)
  if not args.wheel_dir.is_dir():
    print(f"slim_wheels: {args.wheel_dir} is not a directory", file=sys.stderr)
    return 2
  for name, prefix in DROP:
    for wheel in sorted(args.wheel_dir.glob(f"{name}*.whl")):
      saved = slim(wheel, prefix)
      print(f"{wheel.name}: {'-' + format(saved, ',') + ' bytes' if saved else 'unchanged'}")
  for name in RENDERING if args.no_rendering else ():
    for wheel in sorted(args.wheel_dir.glob(f"{name}*.whl")):
      size = wheel.stat().st_size
      wheel.unlink()
      print(f"{wheel.name}: deleted (-{size:,} bytes)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
