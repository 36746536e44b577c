"""Hostile input against finished causal_chain results: every row of `CASES` exits 2 with one line
`c2net: error: ...` and leaves every file of the finished runs byte-identical (checked by SHA-256);
adjusted values are said on stderr before the work; `train --resume` passes over a truncated newest
checkpoint; a killed write's temporary file is gone once the next run has started; property tests
of the override parser and of the numeric options."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from c2net_jax import storage
from c2net_jax.cli import app
from c2net_jax.cli.common import INT_MAX, run_app
from c2net_jax.cli.common import parse_overrides
from c2net_jax.training.program import trained_steps
from c2net_jax.pipeline import PipelineConfig, run_pipeline
from helpers import SMALL_PIPELINE, collect_random

# A finished pipeline run at CPU-test budgets (about a minute: its train stage is the train run
# the checkpoint cases copy).
SMALL = {**SMALL_PIPELINE, "ncm.epochs": 2, "eval.num_steps": 50}
LOOP_FILES = ("loop_state.npz", "loop_state.json", "portable_state.npz")


def _hashes(*roots: Path) -> dict[str, str | None]:
  """SHA-256 of every file (None for a directory) under `roots`."""
  return {
    str(p): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
    for root in roots
    for p in sorted(Path(root).rglob("*"))
  }


def _truncate_params(ckpt: Path) -> None:
  """Cuts every file of orbax's params in checkpoint directory `ckpt` to half its size (the loop
  state files and the network config stay whole)."""
  for p in ckpt.rglob("*"):
    if p.is_file() and p.name not in LOOP_FILES and not p.name.endswith("_network_config.json"):
      p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
  """{"run": a finished pipeline run, "train": its train run, "ncm", "data", "graph"}, and
  damaged or unfinished copies: "trunc" (the train run, its newest checkpoint's params truncated),
  "unfinished" (the train run without run.json), "badspec" (the train run, spec.json cut),
  "partial_fit" (a fit model directory without weights.json), "zero" (a dataset of no rows)."""
  root = tmp_path_factory.mktemp("finished")
  run = root / "run"
  run_pipeline(PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **SMALL), run)
  train = next((run / "stages").glob("train-*/run"))
  out = {
    "run": run,
    "train": train,
    "ncm": next((run / "stages").glob("fit-*/ncm")),
    "data": next((run / "stages").glob("collect-*/transitions.npz")),
    "graph": next((run / "stages").glob("discover-*/graph.json")),
  }
  damaged = root / "damaged"
  for name in ("trunc", "unfinished", "badspec"):
    shutil.copytree(train, damaged / name)
    out[name] = damaged / name
  newest = sorted((damaged / "trunc" / "checkpoints").iterdir())[-1]
  _truncate_params(newest)
  (damaged / "unfinished" / "run.json").unlink()
  (damaged / "badspec" / "spec.json").write_text('{"name": "causal_ch')
  fit = damaged / "partial_fit"
  shutil.copytree(out["ncm"], fit)
  (fit / "curve.json").write_text("{}")  # as `c2net fit` writes it, without its weights.json
  out["partial_fit"] = fit
  from c2net_jax.data import Transitions

  data = Transitions.load(out["data"])
  empty = {f: getattr(data, f)[:0] for f in ("obs", "action", "next_obs", "rewards", "done")}
  empty.update(episode_id=data.episode_id[:0], returns=data.returns[:0])
  import dataclasses

  out["zero"] = dataclasses.replace(data, **empty).save(damaged / "zero.npz")
  out["hashes"] = _hashes(root)
  out["root"] = root
  return out


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)  # default outputs land here, where the check sees them


def fails(capsys, finished, argv: list[str], message: str, notes: bool = False) -> str:
  """Runs `c2net argv`: exit 2, one stderr line `c2net: error: ...` holding `message` (and, with
  `notes`, any `c2net: note: ...` lines), every file of the finished runs unchanged (SHA-256) and
  nothing written in the working directory."""
  cwd = _hashes(Path.cwd())
  capsys.readouterr()
  assert run_app(app, argv) == 2, argv
  err = capsys.readouterr().err
  lines = [
    line
    for line in err.splitlines()
    if line.strip() and not (notes and line.startswith("c2net: note: "))
  ]
  assert len(lines) == 1 and lines[0].startswith("c2net: error: ") and message in lines[0], err
  assert _hashes(finished["root"]) == finished["hashes"]
  assert _hashes(Path.cwd()) == cwd
  return lines[0]


def _rollout(f, *extra: str) -> list[str]:
  return [
    "--policy",
    str(f["train"]),
    "--ncm",
    str(f["ncm"]),
    "--envs",
    "4",
    "--steps",
    "5",
    *extra,
  ]


def _explain(f, *extra: str) -> list[str]:
  return ["explain", "--run", str(f["run"]), *extra, "--out", "x"]


# Each case: (name, argv of the finished runs `f`, the message).
CASES = [
  # a finished result replaced or written into
  (
    "report-over-summary",
    lambda f: ["report", str(f["run"]), "--out", str(f["run"] / "summary.md")],
    "give a file name ending in .html or .htm, not .md",
  ),
  (
    "report-over-its-page",
    lambda f: ["report", str(f["run"]), "--no-explain"],
    "report.html exists; pass --force to overwrite it",
  ),
  (
    "pipeline-into-a-train-run",
    lambda f: ["pipeline", "--env", "causal_chain", "--out", str(f["unfinished"])],
    "is a c2net train run, not a pipeline run",
  ),
  (
    "evaluate-into-a-pipeline-run",
    lambda f: ["evaluate", *_rollout(f), "--out", str(f["run"])],
    "holds a c2net pipeline run (pipeline_config.json)",
  ),
  (
    "sweep-into-a-train-run",
    lambda f: ["sweep", *_rollout(f), "--out", str(f["train"])],
    "holds a c2net train run (run.json)",
  ),
  # a truncated checkpoint
  (
    "collect-truncated",
    lambda f: ["collect", "--policy", str(f["trunc"]), "--out", "t.npz"],
    "its params do not load (truncated or damaged?)",
  ),
  (
    "export-truncated",
    lambda f: ["export", str(f["trunc"]), "--out", "baseline"],
    "its params do not load (truncated or damaged?)",
  ),
  (
    "pipeline-policy-truncated",
    lambda f: ["pipeline", "--policy", str(f["trunc"]), "--out", "p"],
    "its params do not load (truncated or damaged?)",
  ),
  (
    "evaluate-truncated",
    lambda f: ["evaluate", *_rollout(f, "--policy", str(f["trunc"])), "--out", "e"],
    "its params do not load (truncated or damaged?)",
  ),
  # formerly tracebacks
  (
    "fit-zero-rows",
    lambda f: ["fit", "--data", str(f["zero"]), "--graph", str(f["graph"]), "--out", "fit"],
    "0 transition(s) are too few to fit on",
  ),
  (
    "collect-huge",
    lambda f: collect_random("--transitions", "100000000000"),
    "--transitions must be an integer <= 2,147,483,647, got 100,000,000,000",
  ),
  (
    "evaluate-huge",
    lambda f: ["evaluate", *_rollout(f), "--steps", "100000000000", "--out", "e"],
    "--steps must be an integer <= 2,147,483,647",
  ),
  (
    "train-huge-budget",
    lambda f: [
      "train",
      "--env",
      "causal_chain",
      "--out",
      "r",
      "num_timesteps=100000000000000000000",
    ],
    "makes epochs of more than 2,147,483,647 training steps",
  ),
  (
    "seed-huge",
    lambda f: collect_random("--seed", str(2**64)),
    "--seed must be an integer <= 9,223,372,036,854,775,807",
  ),
  (
    "video-causal-chain",
    lambda f: ["video", "--run", str(f["run"]), "--out", "v"],
    "causal_chain has no MuJoCo model to draw",
  ),
  ("render-txt", lambda f: ["render", "--out", "x.txt"], "give a file name ending in .png or .gif"),
  # formerly accepted silently
  (
    "explain-intervene-nan",
    lambda f: _explain(f, "--intervene", "help_0=nan"),
    "--intervene: expected finite numbers",
  ),
  (
    "explain-intervene-range",
    lambda f: _explain(f, "--intervene", "help_0=3"),
    "outside the action range [-1, 1]",
  ),
  (
    "explain-alternative-nan",
    lambda f: _explain(f, "--alternative", "nan,0,0,0"),
    "--alternative: expected finite numbers",
  ),
  (
    "explain-step-past-the-episode",
    lambda f: _explain(f, "--step", "99999"),
    "causal_chain's episodes last 200 steps; give a step in [0, 199]",
  ),
  (
    "evaluate-ncm-without-weights",
    lambda f: ["evaluate", *_rollout(f, "--ncm", str(f["partial_fit"])), "--out", "e"],
    "an incomplete c2net fit model (no weights.json beside curve.json)",
  ),
  (
    "sweep-duplicate-arm",
    lambda f: ["sweep", *_rollout(f), "--lambdas", "0.1,0.1", "--out", "s"],
    "name 0.1 twice",
  ),
  (
    "train-override-set-by-an-option",
    lambda f: ["train", "--env", "causal_chain", "--out", "r", "num_evals=2"],
    "num_evals=2 is set with --num-evals",
  ),
  (
    "train-override-twice",
    lambda f: ["train", "--env", "causal_chain", "--out", "r", "num_envs=8", "num_envs=16"],
    "override num_envs is given twice",
  ),
  (
    "collect-txt",
    lambda f: collect_random("--out", "x.txt"),
    "give a file name ending in .npz, not .txt",
  ),
  # messages
  (
    "train-out-a-file",
    lambda f: ["train", "--env", "causal_chain", "--out", str(f["run"] / "summary.md")],
    "summary.md is a file, not a directory",
  ),
  (
    "pipeline-out-a-file",
    lambda f: ["pipeline", "--env", "causal_chain", "--out", str(f["run"] / "summary.md")],
    "summary.md is a file, not a directory",
  ),
  (
    "corrupt-spec",
    lambda f: ["collect", "--policy", str(f["badspec"]), "--out", "t.npz"],
    "spec.json: not a readable JSON file",
  ),
]


@pytest.mark.parametrize("name, argv, message", CASES, ids=[c[0] for c in CASES])
def test_hostile_input_is_one_line_and_changes_nothing(capsys, finished, name, argv, message):
  fails(capsys, finished, argv(finished), message)


@pytest.mark.parametrize(
  "argv",
  [
    lambda f: ["train", "--env", "causal_chain", "--out", "ro/run"],
    lambda f: ["sweep", *_rollout(f), "--out", "ro/sweep"],
    lambda f: ["collect", "--policy", "random", "--env", "causal_chain", "--out", "ro/t.npz"],
    lambda f: ["report", str(f["run"]), "--out", "ro/r.html", "--no-explain"],
  ],
  ids=["train", "sweep", "collect", "report"],
)
def test_a_read_only_out_is_refused_before_any_work(capsys, finished, monkeypatch, argv):
  (Path.cwd() / "ro").mkdir()
  real = storage.write_error
  monkeypatch.setattr(  # a read-only mount (tests may run as root, whom permissions do not stop)
    storage,
    "write_error",
    lambda d: "Read-only file system" if Path(d).resolve().name == "ro" else real(d),
  )
  fails(capsys, finished, argv(finished), "ro is not writable (Read-only file system)")


def test_no_opengl_is_one_line_before_any_work(capsys, finished, monkeypatch):
  """`render` where no offscreen OpenGL works: one line naming both backends, no MuJoCo error."""
  from c2net_jax.report.video import render

  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.delitem(sys.modules, "OpenGL", raising=False)
  monkeypatch.setattr(render, "probe_backend", lambda backend: f"no {backend} library")
  fails(capsys, finished, ["render", "--out", "r.png"], "no offscreen OpenGL for rendering")


def test_out_of_memory_is_one_line(capsys, finished, monkeypatch):
  import jax

  import c2net_jax.collect

  def oom(*args, **kwargs):
    raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 2720 GB.\nmore")

  monkeypatch.setattr(c2net_jax.collect, "collect_transitions", oom)
  argv = ["collect", "--policy", "random", "--env", "causal_chain", "--out", "t.npz"]
  line = fails(capsys, finished, argv, "RESOURCE_EXHAUSTED: Out of memory allocating 2720 GB.")
  assert line.endswith("use fewer envs or steps, or --env-chunk)")


# --- values adjusted, said before the work ---------------------------------------------------------


class _Stop(ValueError):
  """Raised in place of the work, once the command has validated and said what it adjusts."""


def _stop(*args, **kwargs):
  raise _Stop("stopped before the work")


def test_num_timesteps_rounding_is_said_before_training(capsys, monkeypatch):
  import c2net_jax.training.train

  monkeypatch.setattr(c2net_jax.training.train, "train_baseline", _stop)
  argv = ["train", "--env", "causal_chain", "--out", "r", "num_timesteps=5000"]
  assert run_app(app, argv) == 2
  err = capsys.readouterr().err.splitlines()
  assert (
    err[0] == "c2net: note: num_timesteps 5,000 rounds up to whole epochs: 51,200 steps "
    "(10 epochs of 5,120)"
  ), err
  assert err[-1] == "c2net: error: stopped before the work"


@pytest.mark.parametrize(
  "algo, overrides",
  [("ppo", {"num_timesteps": 5000}), ("sac", {"num_timesteps": 3000, "min_replay_size": 100})],
)
def test_trained_steps_is_what_the_loop_trains(algo, overrides):
  """`trained_steps` counts as the loop's program does (epochs of `env_steps_per_epoch`)."""
  import envs
  from c2net_jax.training import options as loop_options, loop as train_loop
  from c2net_jax.training.train import TrainConfig

  kwargs = {
    "episode_length": envs.spec("causal_chain").episode_length,
    **TrainConfig(env="causal_chain", algo=algo, overrides=overrides).brax_kwargs(),
  }
  c = loop_options.make_config(algo, kwargs)
  program = train_loop.make_program(envs.make("causal_chain"), algo, kwargs)
  total, epochs = trained_steps(algo, c)
  prefill = total - epochs * program.env_steps_per_epoch
  assert epochs == program.num_iterations and total >= c.num_timesteps
  per_actor_step = c.num_envs * c.action_repeat
  assert prefill == (0 if algo == "ppo" else -(-c.min_replay_size // c.num_envs) * per_actor_step)


def test_clamped_sizes_are_said(capsys, finished, monkeypatch):
  import c2net_jax.ncm.evaluation
  import c2net_jax.ncm.head

  monkeypatch.setattr(c2net_jax.ncm.evaluation, "evaluate_models", _stop)
  monkeypatch.setattr(c2net_jax.ncm.head, "distill_weight_head", _stop)
  fit = ["fit", "--data", str(finished["data"]), "--graph", str(finished["graph"]), "--out", "f"]
  assert run_app(app, fit + ["--batch-size", "1000000000"]) == 2
  err = capsys.readouterr().err
  assert "c2net: note: --batch-size 1,000,000,000 is more than the " in err
  assert ": each epoch is one batch of " in err and err.endswith("stopped before the work\n")
  distil = ["distil", "--ncm", str(finished["ncm"]), "--data", str(finished["data"]), "--out", "h"]
  assert run_app(app, distil + ["--states", "100000000"]) == 2
  err = capsys.readouterr().err
  assert "c2net: note: --states 100,000,000 is more than the 4,096 states of --data " in err
  assert _hashes(finished["root"]) == finished["hashes"]


# --- a truncated checkpoint, a killed write, a full disk -------------------------------------------


def test_resume_falls_back_past_a_truncated_newest_checkpoint(capsys, finished, tmp_path):
  """The newest checkpoint's params are cut short: the resume says so, continues from the one
  before it and ends where the uninterrupted run ended (the same loop state and final return)."""
  run = tmp_path / "run"
  shutil.copytree(finished["train"], run)
  (run / "run.json").unlink()
  newest = sorted((run / "checkpoints").iterdir())[-1]
  _truncate_params(newest)
  capsys.readouterr()
  assert run_app(app, ["train", "--resume", str(run)]) == 0
  err = capsys.readouterr().err
  assert f"c2net: note: checkpoint {newest.resolve()}: its params do not load" in err
  assert "resuming from the checkpoint at step" in err
  got, want = (storage.read_json(d / "run.json") for d in (run, finished["train"]))
  assert got["final_return"]["return_mean"] == want["final_return"]["return_mean"]
  assert (newest / "loop_state.npz").read_bytes() == (
    finished["train"] / "checkpoints" / newest.name / "loop_state.npz"
  ).read_bytes()


_KILLED_WRITE = """
import os, sys, time
from c2net_jax import storage
os.fsync = lambda fd: (print("writing", flush=True), time.sleep(600))
storage.write_bytes = storage.atomic_write_bytes(sys.argv[1], b"x" * (1 << 20))
"""


def _killed_write(path: Path) -> Path:
  """The temporary file a process killed (SIGKILL) in the middle of writing `path` leaves."""
  proc = subprocess.Popen(
    [sys.executable, "-c", _KILLED_WRITE, str(path)], stdout=subprocess.PIPE, text=True
  )
  assert proc.stdout.readline().strip() == "writing"
  os.kill(proc.pid, signal.SIGKILL)
  proc.wait()
  (left,) = [p for p in path.parent.iterdir() if storage.is_temporary(p.name)]
  assert left.name.startswith(f".{path.name}.") and left.stat().st_size == 1 << 20
  return left


def test_a_killed_writes_temporary_file_is_gone_once_the_next_run_starts(capsys, tmp_path):
  """A killed `collect --force` left its temporary file: the next collect into that file removes
  it before any work (here the next run stops at a bad option that is checked after the output)."""
  out = tmp_path / "t.npz"
  out.write_bytes(b"an earlier result")
  left = _killed_write(out)
  argv = ["collect", "--policy", "random", "--env", "causal_chain", "--out", str(out), "--force"]
  assert run_app(app, argv + ["--envs", "3", "--devices", "2"]) == 2
  assert not left.exists() and out.read_bytes() == b"an earlier result"
  d = tmp_path / "sweep"  # an output directory's leftovers likewise
  d.mkdir()
  left = _killed_write(d / "sweep.json")
  assert run_app(app, ["sweep", "--policy", "p", "--ncm", "n", "--out", str(d)]) == 2  # no such run
  assert not left.exists()


def test_a_killed_exports_staging_directory_is_gone_once_the_next_export_starts(finished, tmp_path):
  dead = subprocess.Popen([sys.executable, "-c", "pass"])
  dead.wait()
  killed, live = tmp_path / f".tmp-baseline-{dead.pid}", tmp_path / f".tmp-baseline-{os.getpid()}"
  for d in (killed, live):
    (d / "checkpoints").mkdir(parents=True)
  argv = ["export", str(finished["trunc"]), "--out", str(tmp_path / "baseline")]
  assert run_app(app, argv) == 2  # its newest checkpoint is damaged: refused after the clean-up
  assert not killed.exists() and live.exists()


def test_a_write_in_progress_keeps_its_temporary_file(tmp_path):
  """Only a dead writer's temporary file is removed: one whose writer holds it is kept."""
  out = tmp_path / "t.npz"
  proc = subprocess.Popen(
    [sys.executable, "-c", _KILLED_WRITE, str(out)], stdout=subprocess.PIPE, text=True
  )
  try:
    assert proc.stdout.readline().strip() == "writing"
    (live,) = [p for p in tmp_path.iterdir() if storage.is_temporary(p.name)]
    assert storage.remove_stale_temporaries(tmp_path) == [] and live.exists()
    storage.write_text(out, "another writer")  # the file itself can still be written
    assert out.read_text() == "another writer" and live.exists()
  finally:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
  assert storage.remove_stale_temporaries(tmp_path) == [live] and not live.exists()


@pytest.mark.parametrize("existed", [False, True])
def test_a_full_disk_leaves_no_half_made_run(capsys, monkeypatch, tmp_path, existed):
  """Training that fails for want of space before its first checkpoint removes what it wrote; an
  --out that existed is left as it was."""
  import c2net_jax.training.train

  out = tmp_path / "run"
  if existed:
    out.mkdir()

  def no_space(config, out_dir, **kwargs):
    storage.write_json(out_dir / "config.json", {"train": {}})
    storage.write_json(out_dir / "spec.json", {})
    (out_dir / "tensorboard").mkdir()
    raise OSError(28, "No space left on device", str(out_dir / "checkpoints"))

  monkeypatch.setattr(c2net_jax.training.train, "train_baseline", no_space)
  assert run_app(app, ["train", "--env", "causal_chain", "--out", str(out)]) == 2
  err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("c2net: error")]
  assert err and "No space left on device" in err[0] and "finished results are kept" in err[0]
  assert (sorted(out.iterdir()) == []) if existed else not out.exists()


# --- property tests -------------------------------------------------------------------------------

_KEYS = st.from_regex(r"[a-z][a-z_]{0,15}", fullmatch=True)
_JSON = st.recursive(
  st.none()
  | st.booleans()
  | st.integers(-(10**20), 10**20)
  | st.floats(allow_nan=True, allow_infinity=True)
  | st.text(max_size=6),
  lambda inner: st.lists(inner, max_size=3),
  max_leaves=6,
)


def _same(a, b) -> bool:
  if isinstance(a, float) and isinstance(b, float):
    return (math.isnan(a) and math.isnan(b)) or a == b
  if isinstance(a, list) and isinstance(b, list):
    return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
  if isinstance(a, dict) and isinstance(b, dict):
    return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
  return a == b and type(a) is type(b)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(_KEYS, _JSON, max_size=5), st.lists(st.text(max_size=10), max_size=3))
def test_overrides_parse_as_json_or_text(values, texts):
  """key=JSON gives that value back (NaN and infinities too, which the loop's checks refuse);
  a value that is not JSON is kept as its text; a key is whitespace-trimmed."""
  parsed = parse_overrides([f" {k} ={json.dumps(v)}" for k, v in values.items()])
  assert parsed.keys() == values.keys() and all(_same(parsed[k], v) for k, v in values.items())
  for text in texts:
    try:
      expected = json.loads(text)
    except json.JSONDecodeError:
      expected = text
    assert _same(parse_overrides([f"k={text}"])["k"], expected)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=12), _KEYS)
def test_malformed_overrides_are_value_errors(item, key):
  if "=" not in item or not item.split("=", 1)[0].strip():
    with pytest.raises(ValueError, match="key=value|has no key"):
      parse_overrides([item])
  with pytest.raises(ValueError, match=f"override {key} is given twice"):
    parse_overrides([f"{key}=1", f"{key}=2"])


# Hostile values of a numeric option: NaN, infinities, huge, negative, zero, non-numeric.
_HOSTILE = st.one_of(
  st.sampled_from(["nan", "NaN", "inf", "-inf", "1e400", "-0", "0", "-1", "", " ", "abc", "1,2"]),
  st.sampled_from(["0x10", "1_000", "--", "true", str(INT_MAX + 1), str(2**63), str(2**64)]),
  st.integers(-(10**30), -1).map(str),
  st.integers(INT_MAX + 1, 10**30).map(str),
  st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
# Commands on the finished runs, each with the numeric options it takes; the work itself is
# replaced by `_stop`, so a value that passes every check ends there, in one line too.
_COMMANDS = {
  "collect": (
    lambda f: ["collect", "--policy", str(f["train"]), "--out", "t.npz"],
    ["--transitions", "--envs", "--noise", "--gamma", "--seed", "--devices"],
  ),
  "evaluate": (
    lambda f: ["evaluate", *_rollout(f), "--out", "e"],
    [
      "--envs",
      "--steps",
      "--lambda",
      "--tau",
      "--seed",
      "--state-refresh",
      "--devices",
      "--env-chunk",
    ],
  ),
  "sweep": (
    lambda f: ["sweep", *_rollout(f), "--out", "s"],
    ["--envs", "--steps", "--lambdas", "--taus", "--seed", "--devices", "--env-chunk"],
  ),
  "fit": (
    lambda f: ["fit", "--data", str(f["data"]), "--graph", str(f["graph"]), "--out", "f"],
    ["--lr", "--epochs", "--seeds", "--hidden", "--batch-size", "--holdout", "--seed", "--layers"],
  ),
  "explain": (
    _explain,
    ["--episode", "--step", "--unroll", "--seed", "--threshold"],
  ),
  "train": (
    lambda f: ["train", "--env", "causal_chain", "--out", "r"],
    ["--seed", "--num-evals", "--checkpoint-every", "--devices", "--time-limit"],
  ),
}


@settings(
  max_examples=80,
  deadline=None,
  suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
  command=st.sampled_from(sorted(_COMMANDS)),
  picks=st.lists(st.tuples(st.integers(0, 7), _HOSTILE), min_size=1, max_size=2),
)
def test_hostile_numeric_options_on_real_inputs(capsys, finished, monkeypatch, command, picks):
  """Any hostile value of any numeric option, the other inputs real: one line and exit 2, never a
  traceback, nothing written, nothing of the finished runs changed."""
  import c2net_jax.collect
  import c2net_jax.report.explain
  import c2net_jax.ncm.evaluation
  import c2net_jax.training.policy
  import c2net_jax.training.train

  for module, name in (
    (c2net_jax.training.policy, "load_policy"),
    (c2net_jax.collect, "collect_transitions"),
    (c2net_jax.ncm.evaluation, "evaluate_models"),
    (c2net_jax.report.explain, "state_at"),
    (c2net_jax.training.train, "train_baseline"),
  ):
    monkeypatch.setattr(module, name, _stop)
  prefix, options = _COMMANDS[command]
  argv = prefix(finished)
  for i, value in picks:
    argv += [options[i % len(options)], value]
  fails(capsys, finished, argv, "", notes=True)


def test_a_truncated_checkpoint_is_named_without_orbax_noise(finished):
  """`load_params` raises one ValueError naming the checkpoint; nothing else reaches stderr (the
  restore's orphaned callbacks, orbax's warnings and logging) in a fresh interpreter."""
  newest = sorted((finished["trunc"] / "checkpoints").iterdir())[-1]
  code = (
    "import gc, sys, time\nfrom c2net_jax.training.policy import load_params\n"
    f"try:\n  load_params({str(newest)!r})\nexcept ValueError as e:\n  print(e, file=sys.stderr)\n"
    "gc.collect(); time.sleep(1)\n"
  )
  r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
  lines = [line for line in r.stderr.splitlines() if line.strip() and "warp" not in line]
  assert len(lines) == 1 and lines[0].startswith(f"checkpoint {newest}: its params do not load")


def test_nothing_here_touched_the_finished_runs(finished):
  assert _hashes(finished["root"]) == finished["hashes"]
  assert np.isfinite(storage.read_json(finished["run"] / "summary.json")["graph_edges"])
