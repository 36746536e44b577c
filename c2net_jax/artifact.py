"""One file per artifact: named arrays plus JSON metadata, written atomically.

Every saved object (transitions, causal graph, NCM, weight head, linear SCM) is one file that
`save` writes and `load` reads back as `(arrays, meta)`; the object's own `save`/`load` only decide
what goes into each (`read` and, for objects saved as a directory, `read_dir` rebuild it and name
the file in any error). The file is written to a temporary name and renamed into place
(`storage.atomic_write_bytes`), so a killed process leaves the previous file or the new one, never
half of one.

Two containers, chosen by the path's suffix:

* `.npz` (or any suffix but `.json`): the arrays as entries of a NumPy zip archive, plus the entry
  `__artifact__`, a JSON header {"format", "version", "kind", "meta"}. It loads with
  `allow_pickle=False`: arrays of plain dtypes only.
* `.json`: one compact JSON document {"format", "version", "kind", "meta", "arrays": {name:
  {"dtype", "shape", "data"}}}, for small artifacts meant to be read by people (the causal graph).

Array names are "/"-separated paths (`params/Readout_0/Dense_0/kernel`): `save` takes nested dicts
of arrays and `nested` gives them back, so parameter trees keep their structure. `kind` names the
artifact type; `load(path, kind=...)` refuses a file of another kind. `meta` is free-form JSON; its
top-level keys `env` and `spec_fingerprint` are kept for the environment an artifact belongs to
(the types here nest their own fields under other keys).

Files written before the header existed still load: an `.npz` without `__artifact__` gives its
arrays as they are and each 0-d `<name>_json` string entry as `meta[<name>]`; a `.json` document
without the header gives no arrays and the whole document as `meta`; `load_msgpack` reads the flax
msgpack parameter files of that layout. The type reading a file checks that what it needs is
there. Damaged files (empty, truncated, not the container the suffix names) are a `ValueError` of
one line naming the file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping, TypeVar

import numpy as np

from c2net_jax import storage

FORMAT = "c2net-artifact"
VERSION = 1
HEADER = "__artifact__"  # the .npz entry that holds the header
# Names that the .npz writers take themselves.
_TAKEN = (HEADER, "path", "file", "allow_pickle", "compress")
T = TypeVar("T")


def _is_json(path: Path) -> bool:
  return path.suffix.lower() == ".json"


def _header(kind: str | None, meta: Mapping[str, Any]) -> dict[str, Any]:
  if not isinstance(meta, Mapping):
    raise TypeError(f"artifact meta must be a dict, got {type(meta).__name__}")
  return {"format": FORMAT, "version": VERSION, "kind": kind, "meta": storage.jsonable(dict(meta))}


def _flat(arrays: Mapping[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
  """`arrays` with nested dicts flattened to "/"-joined names, every leaf a plain-dtype ndarray."""
  out = {}
  for key, value in arrays.items():
    name = f"{prefix}{key}"
    if not isinstance(key, str) or not key or "/" in key or name in _TAKEN:
      raise ValueError(f"{name!r} cannot name an artifact array")
    if isinstance(value, Mapping):
      out.update(_flat(value, name + "/"))
      continue
    a = np.asarray(value)
    if a.dtype.hasobject:
      raise ValueError(f"artifact array {name!r} has dtype object; only plain dtypes load back")
    out[name] = a
  return out


def nested(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
  """`load`'s flat arrays as nested dicts, split at the "/" of their names."""
  tree: dict[str, Any] = {}
  for name, a in arrays.items():
    *parents, leaf = name.split("/")
    node = tree
    for p in parents:
      node = node.setdefault(p, {})
    node[leaf] = a
  return tree


def save(
  path: str | os.PathLike,
  arrays: Mapping[str, Any],
  meta: Mapping[str, Any],
  *,
  kind: str | None = None,
  compress: bool = False,
) -> Path:
  """Writes `arrays` (name -> array; a nested dict of arrays is stored under "/"-joined names) and
  `meta` (a JSON-able dict) to the one file `path`, atomically. `compress` deflates an .npz (models
  and graphs shrink by about half; large transition files gain little for the time it costs)."""
  path = Path(path)
  header, arrays = _header(kind, meta), _flat(arrays)
  if _is_json(path):
    header["arrays"] = {
      k: {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tolist()}
      for k, a in arrays.items()
    }
    return storage.write_json(path, header, indent=None)
  return storage.write_npz(
    path, compress=compress, **arrays, **{HEADER: np.asarray(json.dumps(header))}
  )


def _meta_of(path: Path, header: Any, kind: str | None) -> dict[str, Any]:
  """The header's meta, after checking that `header` is one this code reads, of `kind` if given."""
  if not isinstance(header, dict) or header.get("format") != FORMAT:
    raise ValueError(f"{path}: not a c2net artifact (its header names no {FORMAT!r} format)")
  version = header.get("version")
  if not isinstance(version, int) or not 1 <= version <= VERSION:
    raise ValueError(f"{path}: artifact version {version!r}; this c2net reads 1 to {VERSION}")
  found = header.get("kind")
  if kind is not None and found != kind:
    what = f"a c2net {found!r} artifact" if found else "a c2net artifact of no kind"
    raise ValueError(f"{path}: {what}, not {kind!r}")
  if not isinstance(header.get("meta"), dict):
    raise ValueError(f"{path}: damaged artifact header (its meta is not an object)")
  return header["meta"]


def _load_json(path: Path, kind: str | None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
  if path.is_dir():
    raise IsADirectoryError(f"{path} is a directory, not a JSON file")
  try:
    doc = json.loads(path.read_bytes())
  except (UnicodeDecodeError, json.JSONDecodeError):
    raise ValueError(f"{path}: not a readable JSON file (truncated or empty?)") from None
  if not isinstance(doc, dict):
    raise ValueError(f"{path}: not a c2net artifact (a JSON {type(doc).__name__}, not an object)")
  if "format" not in doc:  # written before the header existed: the document is the meta
    return {}, doc
  meta = _meta_of(path, doc, kind)
  try:
    arrays = {
      k: np.asarray(v["data"], np.dtype(v["dtype"])).reshape(v["shape"])
      for k, v in doc.get("arrays", {}).items()
    }
  except (KeyError, TypeError, ValueError, AttributeError) as e:
    raise ValueError(f"{path}: damaged artifact arrays ({type(e).__name__}: {e})") from None
  return arrays, meta


def _load_npz(path: Path, kind: str | None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
  arrays = storage.read_npz(path)
  if HEADER not in arrays:  # written before the header existed: JSON strings are named *_json
    meta = {}
    for name in [
      k for k, a in arrays.items() if k.endswith("_json") and a.ndim == 0 and a.dtype.kind == "U"
    ]:
      try:
        meta[name[: -len("_json")]] = json.loads(str(arrays.pop(name)))
      except json.JSONDecodeError as e:
        raise ValueError(f"{path}: entry {name!r} is not JSON ({e})") from None
    return arrays, meta
  try:
    header = json.loads(str(arrays.pop(HEADER)))
  except json.JSONDecodeError as e:
    raise ValueError(f"{path}: damaged artifact header ({e})") from None
  return arrays, _meta_of(path, header, kind)


def load(
  path: str | os.PathLike, kind: str | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
  """(arrays, meta) of the artifact at `path`; a ValueError naming the file if it is damaged, not
  an artifact, or (with `kind`) an artifact of another kind; FileNotFoundError if it is missing."""
  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"no file at {path}")
  return _load_json(path, kind) if _is_json(path) else _load_npz(path, kind)


def load_msgpack(path: str | os.PathLike) -> dict[str, Any]:
  """The parameter tree of a flax msgpack file (how parameters were saved before `save`); a
  ValueError naming the file if it is damaged."""
  import flax.serialization

  path = Path(path)
  if not path.is_file():
    raise FileNotFoundError(f"no file at {path}")
  try:
    tree = flax.serialization.msgpack_restore(path.read_bytes())
  except ValueError:
    raise ValueError(f"{path}: not a readable msgpack file (truncated or empty?)") from None
  if not isinstance(tree, dict):
    raise ValueError(f"{path}: not a parameter tree (a {type(tree).__name__})")
  return tree


def read(
  path: str | os.PathLike,
  build: Callable[[dict[str, Any], dict[str, Any]], T],
  what: str,
  kind: str | None = None,
) -> T:
  """`build(nested(arrays), meta)` of the artifact at `path`: how each type reads its file.

  A missing file is a FileNotFoundError "no <what> at <path>"; a file that lacks what `build` reads
  (a KeyError, TypeError, ValueError or IndexError in it) a ValueError "<path> is not a c2net <what>".
  """
  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"no {what} at {path}")
  arrays, meta = load(path, kind)
  try:
    return build(nested(arrays), meta)
  except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
    raise ValueError(f"{path} is not a c2net {what} ({type(e).__name__}: {e})") from None


def read_dir(
  directory: str | os.PathLike,
  file: str,
  build: Callable[[dict[str, Any], dict[str, Any]], T],
  what: str,
  kind: str,
  legacy: tuple[str, Callable[[Path, dict[str, Any]], tuple[dict[str, Any], dict[str, Any]]]],
) -> T:
  """`read` of the artifact `file` in `directory`, for types saved as a directory; or, where only the
  earlier layout is there, `build(*parts(directory, meta))` with (name, parts) = `legacy`: `meta` is
  the document of its JSON file `name`. FileNotFoundError "no <what> in <directory>" if neither is."""
  directory = Path(directory)
  name, parts = legacy
  if (directory / file).exists():
    return read(directory / file, build, what, kind)
  if (directory / name).is_file():  # the earlier layout
    return read(directory / name, lambda _, meta: build(*parts(directory, meta)), what)
  raise FileNotFoundError(f"no {what} in {directory}")
