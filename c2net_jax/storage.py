"""Atomic, resumable file output: a killed run never leaves a half-written result behind."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import importlib.metadata
import json
import glob
import hashlib
import os
import platform
import re
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(x: Any) -> Any:
  if dataclasses.is_dataclass(x) and not isinstance(x, type):
    return jsonable(dataclasses.asdict(x))
  if isinstance(x, dict):
    return {str(k): jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [jsonable(v) for v in x]
  if isinstance(x, (np.generic,)):
    return x.item()
  if isinstance(x, np.ndarray):
    return x.tolist()
  if hasattr(x, "__array__") and hasattr(x, "shape"):
    return np.asarray(x).tolist()
  if isinstance(x, Path):
    return str(x)
  if isinstance(x, float) and not np.isfinite(x):
    return str(x)
  return x


PACKAGES = (
  "jax",
  "jaxlib",
  "brax",
  "mujoco",
  "mujoco-mjx",
  "flax",
  "optax",
  "jraph",
  "numpy",
  "scipy",
  "orbax-checkpoint",
)


def package_versions() -> dict[str, str | None]:
  """Python's and the pipeline's package versions (None: not installed), recorded beside every result:
  the same code and seed give other numbers under other versions, so a result names the ones it had."""
  versions: dict[str, str | None] = {"python": platform.python_version()}
  for name in PACKAGES:
    try:
      versions[name] = importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
      versions[name] = None
  return versions


def host_cpu() -> dict[str, Any]:
  """This machine's CPU, recorded beside CPU results: the first core's model name, the core count and
  its x86 vector extensions (avx*, sse4*, fma*; XLA:CPU compiles for them), from /proc/cpuinfo
  (where it is absent: the platform's processor name and no flags)."""
  try:
    lines = Path("/proc/cpuinfo").read_text().splitlines()
  except OSError:
    lines = []
  field = lambda key: next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith(key)), "")  # noqa: E731
  vector = ("avx", "sse4", "fma")
  return {
    "model": field("model name") or platform.processor(),
    "cores": os.cpu_count(),
    "flags": [f for f in field("flags").split() if f.startswith(vector)],
  }


def _umask() -> int:
  mask = os.umask(0)
  os.umask(mask)
  return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give: mkstemp's temp files are 0600


# A temporary file of `atomic_write_bytes`: "." + the file's name + "." + mkstemp's 8 characters + ".tmp".
_TEMPORARY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


def _temporary(path: Path) -> tuple[int, str]:
  """(fd, name) of a new temporary file beside `path`, held under an exclusive flock while it is
  written: `remove_stale_temporaries` removes only temporary files nobody holds (a killed writer's)."""
  while True:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
      fcntl.flock(fd, fcntl.LOCK_EX)
    except OSError:  # a file system without flock: no temporary file there is ever removed
      return fd, tmp
    if os.fstat(fd).st_nlink:  # not removed as stale between its creation and the lock
      return fd, tmp
    os.close(fd)


def _is_stale_write(p: Path) -> bool:
  """Whether `p` is a temporary file of `atomic_write_bytes` that no live writer holds."""
  try:
    fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW)
  except OSError:
    return False
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except OSError:
    os.close(fd)
    return False
  try:
    if os.fstat(fd).st_nlink:
      p.unlink(missing_ok=True)  # under the lock: a writer that opened it waits, then sees it gone
    return True
  finally:
    os.close(fd)


def remove_stale_temporaries(
  directory: str | os.PathLike, name: str | None = None, recursive: bool = False
) -> list[Path]:
  """Removes the temporary files that killed atomic writes left in `directory` (of the file `name`
  only, when given; in its subdirectories too with `recursive`); a write still in progress keeps
  its file. Returns the paths removed."""
  d = Path(directory)
  if not d.is_dir():
    return []
  pattern = f".{glob.escape(name)}.*.tmp" if name is not None else ".*.tmp"
  found = d.rglob(pattern) if recursive else d.glob(pattern)
  return [
    p for p in sorted(found) if _TEMPORARY.match(p.name) and p.is_file() and _is_stale_write(p)
  ]


def write_error(directory: str | os.PathLike) -> str | None:
  """None if a file can be created in the existing `directory`, else why not (read-only file
  system, no permission): an output is checked before the work, not found unwritable after it."""
  try:
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".c2net-write-test.", suffix=".tmp")
  except OSError as e:
    return e.strerror or str(e)
  os.close(fd)
  Path(tmp).unlink(missing_ok=True)
  return None


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
  """Writes `data` to a temp file beside `path`, fsyncs it, then renames it over `path`.

  The file gets the mode a plain `open(path, "w")` would give (0666 less the umask at import).
  Temporary files of `path` that killed writes left are removed first.
  """
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  remove_stale_temporaries(path.parent, path.name)
  fd, tmp = _temporary(path)
  try:
    os.fchmod(fd, _FILE_MODE)
    with os.fdopen(fd, "wb", closefd=False) as f:
      f.write(data)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.unlink(tmp)
    raise
  finally:
    os.close(fd)  # the lock is held until the file has its name
  return path


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> Path:
  """Atomically writes `obj` (dataclasses, numpy and JAX arrays allowed) as JSON (`indent=None`: compact)."""
  separators = None if indent is not None else (",", ":")
  return atomic_write_bytes(
    path, (json.dumps(jsonable(obj), indent=indent, separators=separators) + "\n").encode()
  )


def read_json(path: str | os.PathLike) -> Any:
  """The JSON document at `path`; a damaged one (empty, truncated, not JSON) is a ValueError naming it."""
  with open(path, "rb") as f:
    raw = f.read()
  try:
    return json.loads(raw)
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise ValueError(f"{path}: not a readable JSON file (truncated or empty?): {e}") from None


def write_text(path: str | os.PathLike, text: str) -> Path:
  return atomic_write_bytes(path, text.encode())


def write_npz(path: str | os.PathLike, compress: bool = False, **arrays: Any) -> Path:
  """Atomically writes arrays to an .npz file (zip-deflated with `compress`; `np.load` reads both)."""
  import io

  buf = io.BytesIO()
  (np.savez_compressed if compress else np.savez)(
    buf, **{k: np.asarray(v) for k, v in arrays.items()}
  )
  return atomic_write_bytes(path, buf.getvalue())


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
  """Every array of the .npz file at `path`, read in full; a damaged or non-.npz file is a ValueError naming it."""
  import zipfile
  import zlib

  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"no file at {path}")
  if path.is_dir():
    raise IsADirectoryError(f"{path} is a directory, not an .npz file")
  try:
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):
      raise ValueError("not an .npz archive")
    with z:
      return {name: z[name] for name in z.files}
  except (zipfile.BadZipFile, EOFError, ValueError, OSError, zlib.error):
    raise ValueError(f"{path}: not a readable .npz file (truncated or empty?)") from None


def append_jsonl(path: str | os.PathLike, record: dict[str, Any]) -> None:
  """Appends one JSON line (line-buffered; a torn last line is skipped by `read_jsonl`)."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  with open(path, "a") as f:
    f.write(json.dumps(jsonable(record)) + "\n")
    f.flush()


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
  out = []
  with open(path) as f:
    for line in f:
      try:
        out.append(json.loads(line))
      except json.JSONDecodeError:
        continue
  return out


class LockedError(FileExistsError):
  """Another process holds the directory's lock."""


@contextlib.contextmanager
def locked(directory: str | os.PathLike, what: str = "run", wait: float = 1.0):
  """Holds an exclusive OS lock (flock) on `directory` itself, created if missing, while the block
  runs; a second writer is refused with `LockedError` after `wait` seconds of retrying (so a brief
  `check_unlocked` probe never turns a real writer away). No file is written for it, and the lock
  ends with the process, so a killed run never leaves a stale one."""
  d = Path(directory)
  d.mkdir(parents=True, exist_ok=True)
  fd = os.open(d, os.O_RDONLY)
  try:
    deadline = time.monotonic() + wait
    while True:
      try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        break
      except BlockingIOError:
        if time.monotonic() >= deadline:
          raise LockedError(f"{d}: another {what} is writing into this directory") from None
        time.sleep(0.01)
    yield d
  finally:
    os.close(fd)


def check_unlocked(directory: str | os.PathLike, what: str = "run") -> None:
  """Raises `LockedError` when another process holds `directory`'s lock (see `locked`); a missing
  directory is unlocked. Holds the lock only for the check, so call it before, not inside, `locked`."""
  if Path(directory).is_dir():
    with locked(directory, what, wait=0.0):
      pass


def is_temporary(name: str) -> bool:
  """Whether `name` is a temporary file of an atomic write in progress (or killed) in its directory."""
  return name.startswith(".") and name.endswith(".tmp")


def file_digest(path: str | Path) -> str:
  """The SHA-256 of a file's bytes, in hex (what keys a result on a given input file)."""
  return hashlib.sha256(Path(path).read_bytes()).hexdigest()
