"""Checks of a command's output paths, before any work: writable, not another command's result, not
overwritten without --force; what killed writes left there is removed."""

from __future__ import annotations

from pathlib import Path

# The files that mark a directory as another command's result: no other command writes into it.
RESULT_MARKERS = {
  "run.json": "a c2net train run",
  "spec.json": "a c2net train run",
  "pipeline_config.json": "a c2net pipeline run",
  "summary.json": "a c2net pipeline run",
  "sweep.json": "a c2net sweep result",
  "evaluation.json": "a c2net evaluate result",
  "head.npz": "a c2net distil head",
  "baseline.json": "a c2net export baseline",
}


def check_writable(flag: str, path: Path) -> None:
  """Refuses, before any work, an output path whose nearest existing directory cannot be written
  (read-only file system, no permission), or that lies below a file."""
  from c2net_jax import storage

  path = Path(path)
  where = path if path.is_dir() else path.parent
  while not where.exists() and where != where.parent:
    where = where.parent
  if where.exists() and not where.is_dir():
    raise NotADirectoryError(f"{flag} {path}: {where} is a file, not a directory")
  why = storage.write_error(where)
  if why is not None:
    raise PermissionError(f"{flag} {path}: {where} is not writable ({why})")


def check_output_path(flag: str, path: Path, *subdirs: str) -> None:
  """Refuses, before any work, an output directory that is a file or cannot be written; removes
  the temporary files killed writes left in it (and in its `subdirs`)."""
  from c2net_jax import storage

  path = Path(path)
  if path.exists() and not path.is_dir():
    raise NotADirectoryError(f"{flag} {path} is a file, not a directory")
  check_writable(flag, path)
  for d in (path, *(path / name for name in subdirs)):
    storage.remove_stale_temporaries(d)


def check_output_dir(flag: str, path: Path, force: bool, *results: str) -> None:
  """Refuses, before any work, an output directory that is a file, cannot be written, holds another
  command's result (`RESULT_MARKERS`) or already holds one of `results` (file or directory names
  inside it) from a previous run, unless `force`. Removes what killed writes left in it (and in
  the directories among `results`)."""
  path = Path(path)
  if path.exists() and not path.is_dir():
    raise NotADirectoryError(f"{flag} {path} is a file, not a directory")
  others = [n for n in RESULT_MARKERS if n not in results and (path / n).is_file()]
  if others:
    raise FileExistsError(
      f"{flag} {path} holds {RESULT_MARKERS[others[0]]} ({others[0]}); choose another --out"
    )
  found = [name for name in results if (path / name).exists()]
  if found and not force:
    raise FileExistsError(
      f"{flag} {path} already holds {found[0]} from a previous run; pass --force to overwrite it"
    )
  check_output_path(flag, path, *results)


def check_output_file(
  flag: str,
  path: Path,
  force: bool = False,
  *extra: Path,
  suffixes: tuple[str, ...] = (".npz",),
  example: str = "transitions.npz",
) -> None:
  """Refuses, before any work, an output file that cannot be written, does not end in one of
  `suffixes` or would overwrite one (without --force); removes what killed writes of it left.

  `extra`: files written beside `path` that get the same treatment. `example`: the file name a
  directory given as `path` is told to hold."""
  from c2net_jax import storage

  if Path(path).suffix.lower() not in suffixes and not Path(path).is_dir():
    raise ValueError(
      f"{flag} {path}: give a file name ending in {' or '.join(suffixes)}"
      + (f", not {Path(path).suffix}" if Path(path).suffix else "")
    )
  for p in (Path(path), *map(Path, extra)):
    where = f"{flag} {path}" if p == Path(path) else f"{flag} {path}: {p}"
    if p.is_dir():
      raise IsADirectoryError(
        f"{where} is a directory"
        + (f"; give a file path such as {p / example}" if p == Path(path) else "")
      )
    if p.exists() and not force:
      raise FileExistsError(f"{where} exists; pass --force to overwrite it")
  parent = Path(path).parent
  while not parent.exists() and parent != parent.parent:
    parent = parent.parent
  if parent.exists() and not parent.is_dir():
    raise NotADirectoryError(f"{flag} {path}: {parent} is a file, not a directory")
  check_writable(flag, Path(path))
  for p in (Path(path), *map(Path, extra)):
    storage.remove_stale_temporaries(p.parent, p.name)
