"""A pipeline run directory: where every stage's output lives and whether it is finished.

`ROOT/stages/<stage>-<key>/` holds one stage's output; the key hashes the stage's payload (its
resolved config and the keys of the stages it reads), so a changed option changes the keys of that
stage and of everything downstream of it only. A stage is finished once its `done.json` exists
(written atomically, last). `SCHEMA` versions the payloads: when what a stage computes changes
without any option changing, raising it gives every stage a new key.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Callable

from c2net_jax import storage

SCHEMA = 2
STAGES = (
  "train",
  "collect",
  "discover",
  "fit",
  "head",
  "sweep",
  "report",
)  # head: state_weights="head"

# The train stage's copy of a Brax-saved `--policy` (with its full sidecar, `policy.save_brax_policy`).
BRAX_POLICY = "policy.pkl"

StageProgressFn = Callable[[str, str, dict[str, Any]], None]  # (stage, event, info)


def stage_key(payload: Any) -> str:
  """12 hex digits of the SHA-256 of the payload's canonical JSON (with the schema version)."""
  text = json.dumps(storage.jsonable({"schema": SCHEMA, **payload}), sort_keys=True)
  return hashlib.sha256(text.encode()).hexdigest()[:12]


class Stage:
  """One stage of one run: its key, directory and payload."""

  def __init__(self, root: Path, name: str, payload: dict[str, Any]):
    if name not in STAGES:
      raise ValueError(f"unknown stage {name!r}; stages: {', '.join(STAGES)}")
    self.name = name
    self.payload = payload
    self.key = stage_key(payload)
    self.dir = Path(root) / "stages" / f"{name}-{self.key}"

  @property
  def done(self) -> bool:
    return (self.dir / "done.json").exists()

  def info(self) -> dict[str, Any]:
    """What the finished stage recorded in done.json."""
    return storage.read_json(self.dir / "done.json")

  def run(
    self, body: Callable[[Path], dict[str, Any]], emit: StageProgressFn, keep: bool = False
  ) -> dict[str, Any]:
    """Runs `body(dir)` unless the stage is finished; returns its recorded info (with `wall_s`).

    What a killed earlier attempt left in the directory is cleared first unless `keep` (a train
    stage that resumes from its checkpoint)."""
    if self.done:
      emit(self.name, "skipped", {"dir": str(self.dir)})
      return self.info()
    emit(self.name, "start", {"dir": str(self.dir)})
    t0 = time.perf_counter()
    if self.dir.exists() and not keep:
      shutil.rmtree(self.dir)
    self.dir.mkdir(parents=True, exist_ok=True)
    storage.write_json(self.dir / "config.json", {"schema": SCHEMA, **self.payload})
    info = body(self.dir)
    info["wall_s"] = time.perf_counter() - t0
    storage.write_json(self.dir / "done.json", {"stage": self.name, "key": self.key, **info})
    emit(self.name, "done", info)
    return info


class RunDir:
  """The files of a pipeline run, named in one place for the pipeline, the CLI and scripts.

  For a finished run the stage keys come from its summary.json, so `stage_dir("fit")` is the NCM
  stage that produced the reported numbers even when other configs left stages beside it."""

  def __init__(self, root: str | Path):
    self.root = Path(root)

  config_json = property(lambda self: self.root / "pipeline_config.json")
  summary_json = property(lambda self: self.root / "summary.json")
  # Written when the run stopped for good before its sweep ({"stage", "error"}): its graph leaves
  # nothing to correct (`ncm.topology.NoActionRewardPath`). A later run of the directory clears it.
  stopped_json = property(lambda self: self.root / "stopped.json")
  summary_md = property(lambda self: self.root / "summary.md")

  def stage(self, name: str, payload: dict[str, Any]) -> Stage:
    return Stage(self.root, name, payload)

  def summary(self) -> dict[str, Any]:
    if not self.summary_json.is_file():
      raise ValueError(f"{self.root} is not a finished pipeline run (no summary.json)")
    return storage.read_json(self.summary_json)

  def stage_dir(self, name: str) -> Path:
    """The directory of stage `name` of the finished run (ValueError if it has none)."""
    keys = self.summary()["stage_keys"]
    if name not in keys:
      raise ValueError(f"{self.root}: the finished run has no {name} stage")
    return self.root / "stages" / f"{name}-{keys[name]}"

  def stage_dirs(self, name: str) -> list[Path]:
    """Every finished directory of stage `name` under this run (any config)."""
    return sorted(d for d in (self.root / "stages").glob(f"{name}-*") if (d / "done.json").exists())

  def policy(self) -> Path:
    """The policy the run corrected: its train stage's run, the `--policy` directory it was given,
    or the train stage's copy of the Brax-saved policy file it was given.

    A relative `--policy` is found from the working directory, else from the run directory's
    ancestors (a run committed in a repository names its policy relative to the repository)."""
    summary = self.summary()
    given = summary["config"].get("policy")
    if not given:
      return self.stage_dir("train") / "run"
    if "train" in summary.get("stage_keys", {}):
      kept = self.stage_dir("train") / BRAX_POLICY  # a Brax-saved policy, kept by the train stage
      if kept.is_file():
        return kept
    path = Path(given)
    if path.is_absolute() or (path / "run.json").is_file():
      return path
    for base in self.root.resolve().parents:
      if (base / path / "run.json").is_file():
        return base / path
    raise ValueError(f"{self.root}: its policy {given} is not found from here or above the run")

  def transitions(self) -> Path:
    return self.stage_dir("collect") / "transitions.npz"

  def graph(self) -> Path:
    return self.stage_dir("discover") / "graph.json"

  def ncm(self) -> Path:
    return self.stage_dir("fit") / "ncm"

  def state_model(self) -> Path:
    return self.stage_dir("fit") / "scm.npz"

  def sweep(self) -> Path:
    return self.stage_dir("sweep") / "sweep.json"
