"""Checkpoints of the resumable training loop, with exact resume.

A checkpoint is a directory `checkpoints/{step:012d}/`:
  orbax params + {algo}_network_config.json   Brax's own checkpoint format (what `load_policy` reads)
  loop_state.npz                              every leaf of `LoopState`, in `jax.tree.leaves` order
  portable_state.npz                          PPO: the leaves of `loop_program.portable(state)`, the
                                              state without its env states (megabytes where the
                                              full state of thousands of MJX envs is tens)
  loop_state.json                             step, iteration, leaf counts and the caller's metadata
A run resumes exactly from `loop_state.npz`; from `portable_state.npz` alone (a run directory that
travelled: `train.export_state`) it resumes with its env states drawn anew (`load_portable`).
It is written into a temporary sibling directory and renamed into place, so a run killed while
writing leaves no half-written checkpoint under a step name (a checkpoint being replaced is moved
aside first and removed only once its successor is in place). The loop state (large for SAC: it
holds the replay buffer) is kept in the newest `LOOP_STATES_KEPT` checkpoints only; older ones
keep their params. Listing checkpoints needs neither Brax nor the loop's programs.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.training import program as loop_program
from c2net_jax import storage

if TYPE_CHECKING:
  from c2net_jax.training.program import LoopState, Program

LOOP_STATE = "loop_state.npz"
PORTABLE_STATE = "portable_state.npz"
LOOP_META = "loop_state.json"
LOOP_STATES_KEPT = 2


def _step_dirs(root: Path) -> list[Path]:
  return (
    sorted(
      (p for p in root.iterdir() if p.name.isdigit() and p.is_dir()), key=lambda p: int(p.name)
    )
    if root.is_dir()
    else []
  )


def resumable_steps(root: str | Path) -> list[int]:
  """Steps of the checkpoints under `root` that hold a full loop state, ascending."""
  return [
    int(p.name)
    for p in _step_dirs(Path(root))
    if (p / LOOP_STATE).exists() and (p / LOOP_META).exists()
  ]


def portable_steps(root: str | Path) -> list[int]:
  """Steps of the checkpoints under `root` that hold a portable state, ascending."""
  return [
    int(p.name)
    for p in _step_dirs(Path(root))
    if (p / PORTABLE_STATE).exists() and (p / LOOP_META).exists()
  ]


def resume_steps(root: str | Path) -> list[int]:
  """Steps of the checkpoints under `root` a run can resume from (a full or a portable state)."""
  return sorted(set(resumable_steps(root)) | set(portable_steps(root)))


def clear_partial(root: str | Path) -> None:
  """Tidies after a run killed while writing a checkpoint: removes its temporary directories, and
  puts back a checkpoint it had moved aside to replace (or drops that copy if the new one is in
  place)."""
  root = Path(root)
  if root.is_dir():
    for p in root.glob(".tmp-*"):
      shutil.rmtree(p, ignore_errors=True)
    for p in root.glob(".old-*"):
      name = p.name.split("-")[1]
      if (root / name).exists():
        shutil.rmtree(p, ignore_errors=True)
      else:
        os.replace(p, root / name)


def save_checkpoint(
  root: str | Path,
  step: int,
  program: Program,
  state: LoopState,
  meta: dict[str, Any] | None = None,
) -> Path:
  """Writes checkpoint `root/{step:012d}` (params in Brax's format + the loop state), atomically."""
  from brax.training import checkpoint as brax_checkpoint

  root = Path(root).resolve()  # orbax wants an absolute path
  root.mkdir(parents=True, exist_ok=True)
  tmp = root / f".tmp-{step:012d}-{os.getpid()}"
  shutil.rmtree(tmp, ignore_errors=True)
  name = f"{step:012d}"
  params = jax.device_get(program.policy_params(state.training_state))
  brax_checkpoint.save(
    tmp, step, params, program.network_config(), f"{program.algo}_network_config.json"
  )
  staged = tmp / name
  leaves = jax.tree.leaves(state)
  _write_npz(staged / LOOP_STATE, leaves)
  record = {
    "step": step,
    "iteration": int(state.iteration),
    "algo": program.algo,
    "num_leaves": len(leaves),
    "meta": meta or {},
  }
  if program.redraw_envs is not None:
    portable = jax.tree.leaves(loop_program.portable(state))
    _write_npz(staged / PORTABLE_STATE, portable)
    record["num_portable_leaves"] = len(portable)
  storage.write_json(staged / LOOP_META, record)
  final = root / name
  old = root / f".old-{name}-{os.getpid()}"
  if final.exists():  # only when an older state was resumed on purpose: replace that checkpoint
    os.replace(final, old)  # kept until the new one is in place (`clear_partial` restores it)
  os.replace(staged, final)
  shutil.rmtree(old, ignore_errors=True)
  shutil.rmtree(tmp, ignore_errors=True)
  for old in [root / f"{s:012d}" for s in resume_steps(root)][:-LOOP_STATES_KEPT]:
    (old / LOOP_STATE).unlink(missing_ok=True)
    (old / PORTABLE_STATE).unlink(missing_ok=True)
  return final


def _write_npz(path: Path, leaves: list[Any]) -> None:
  with open(path, "wb") as f:
    np.savez(f, *[np.asarray(x) for x in leaves])
    f.flush()
    os.fsync(f.fileno())


def _read_meta(path: Path) -> dict[str, Any]:
  try:
    info = storage.read_json(path / LOOP_META)
  except (ValueError, UnicodeDecodeError):
    raise ValueError(
      f"{path / LOOP_META}: not a readable JSON file (truncated or empty?)"
    ) from None
  if not isinstance(info, dict) or not isinstance(info.get("meta"), dict):
    raise ValueError(f"{path / LOOP_META} is not a loop-state record")
  return info


def _read_leaves(
  file: Path, template: Callable[[], Any], program: Program, info: dict[str, Any]
) -> Any:
  """The pytree of `template()`'s structure stored in `file`, each array checked against it (the
  file is read first, so a damaged one is named before any program is traced)."""
  arrays = storage.read_npz(file)
  try:
    leaves = [arrays[f"arr_{i}"] for i in range(len(arrays))]
  except KeyError:
    raise ValueError(f"{file} is not a loop state (arrays {sorted(arrays)})") from None
  expected, treedef = jax.tree.flatten(template())
  if info.get("algo") != program.algo or len(leaves) != len(expected):
    raise ValueError(
      f"checkpoint {file.parent} holds a {info.get('algo')} state with {len(leaves)} arrays; this "
      f"run needs a {program.algo} state with {len(expected)}"
    )
  for i, (got, want) in enumerate(zip(leaves, expected)):
    if got.shape != want.shape or got.dtype != want.dtype:
      raise ValueError(
        f"checkpoint {file.parent} does not match this run's config: array {i} is "
        f"{got.dtype}{list(got.shape)}, expected {want.dtype}{list(want.shape)}"
      )
  return jax.tree.unflatten(treedef, [jnp.asarray(x) for x in leaves])


def load_checkpoint(path: str | Path, program: Program) -> tuple[LoopState, dict[str, Any]]:
  """The loop state of checkpoint directory `path` and its metadata; checked against `program`."""
  path = Path(path)
  info = _read_meta(path)
  state = _read_leaves(path / LOOP_STATE, lambda: jax.eval_shape(program.init), program, info)
  return program.place(state), info["meta"]


def load_portable(path: str | Path, program: Program) -> tuple[LoopState, dict[str, Any]]:
  """The loop state of checkpoint `path` from its portable state, with the env states drawn anew
  (`program.redraw_envs`: each env starts a fresh episode); its metadata. The params, optimiser
  state, normaliser, counters and keys are the saved ones bit for bit."""
  path = Path(path)
  if program.redraw_envs is None:
    raise ValueError(
      f"checkpoint {path}: a {program.algo} run resumes only from a full loop state "
      f"({LOOP_STATE}); its replay buffer does not travel"
    )
  info = _read_meta(path)
  template = lambda: loop_program.portable(jax.eval_shape(program.init))  # noqa: E731
  state = _read_leaves(path / PORTABLE_STATE, template, program, info)
  return program.place(program.redraw_envs(state)), info["meta"]
