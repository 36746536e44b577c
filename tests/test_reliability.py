"""Bad input to the `c2net` command line fails in one line `c2net: error: ...` with exit code 2, before
any work or write: the files that existed are byte-identical afterwards and no file is added."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import envs
from c2net_jax import storage
from c2net_jax.training import loop as train_loop
from c2net_jax.cli import app, main
from c2net_jax.cli.common import run_app
from c2net_jax.cli.common import parse_overrides
from c2net_jax.data import Transitions
from c2net_jax.evaluate.rollout import EvalConfig
from c2net_jax.training.train import PRESETS, TrainConfig
from helpers import NO_SUCH_MODELS, collect_random

TRANSITIONS, ENVS = 2048, 16


def _snapshot(*roots: Path) -> dict[str, bytes | None]:
  """Every file (its bytes) and directory (None) under `roots`."""
  out: dict[str, bytes | None] = {}
  for root in roots:
    for p in sorted(Path(root).rglob("*")):
      out[str(p)] = p.read_bytes() if p.is_file() else None
  return out


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
  """A causal_chain dataset and its graph, made through the CLI: {"dir", "data", "graph"}."""
  root = tmp_path_factory.mktemp("chain")
  data, out = root / "d.npz", root / "graph"
  assert (
    run_app(
      app,
      collect_random("--transitions", str(TRANSITIONS), "--envs", str(ENVS), "--out", str(data)),
    )
    == 0
  )
  assert run_app(app, ["discover", "--data", str(data), "--out", str(out)]) == 0
  return {"dir": root, "data": data, "graph": out / "graph.json"}


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)  # any default output lands here, where the snapshot sees it


def fails(capsys, argv: list[str], message: str, *roots: Path) -> str:
  """Runs `c2net argv`; asserts exit 2, one non-empty stderr line naming `message`, and `roots` unchanged."""
  roots = (Path.cwd(),) + roots
  capsys.readouterr()
  before = _snapshot(*roots)
  assert run_app(app, argv) == 2, argv
  err = capsys.readouterr().err
  lines = [line for line in err.splitlines() if line.strip()]
  assert len(lines) == 1 and lines[0].startswith("c2net: error: ") and message in lines[0], err
  after = _snapshot(*roots)
  assert after.keys() == before.keys(), sorted(set(after) ^ set(before))
  assert all(after[k] == before[k] for k in before), [k for k in before if after[k] != before[k]]
  return lines[0]


# --- usage errors of the CLI framework --------------------------------------------------------------


@pytest.mark.parametrize(
  "argv, message",
  [
    (["evaluate", "--policy", "p", "--ncm", "n", "--envs", "abc"], "Invalid value for '--envs'"),
    (["sweep", "--policy", "p", "--ncm", "n", "--steps", "1.5"], "Invalid value for '--steps'"),
    (["collect", "--policy", "random", "--bogus"], "No such option: --bogus"),
    (["collect", "--policy"], "'--policy' requires an argument"),
    (["fit", "--graph", "g.json"], "Missing option '--data'"),
    (["train", "--seed", "x"], "Invalid value for '--seed'"),
    (["nosuch"], "No such command 'nosuch'"),
  ],
)
def test_usage_errors_are_one_line(capsys, argv, message):
  line = fails(capsys, argv, message)
  assert "--help" in line


def test_main_exits_2_on_a_usage_error(capsys):
  with pytest.raises(SystemExit) as e:
    main(["collect", "--bogus"])
  assert e.value.code == 2
  assert capsys.readouterr().err.startswith("c2net: error: No such option: --bogus")


def test_help_still_works(capsys):
  assert run_app(app, ["--help"]) == 0
  assert "collect" in capsys.readouterr().out
  assert run_app(app, ["collect", "--help"]) == 0
  assert "--force" in capsys.readouterr().out
  assert run_app(app, []) in (0, 2)  # no command: the help, as click gives it
  captured = capsys.readouterr()
  assert "collect" in captured.out and "error" not in captured.err


# --- training options given as key=value ------------------------------------------------------------


@pytest.mark.parametrize(
  "algo, item, message",
  [
    ("ppo", "num_envs=0", "num_envs must be an integer >= 1, got 0"),
    ("ppo", "batch_size=0", "batch_size must be an integer >= 1, got 0"),
    ("ppo", "num_timesteps=abc", "num_timesteps must be an integer >= 1, got 'abc'"),
    ("ppo", "num_timesteps=0", "num_timesteps must be an integer >= 1, got 0"),
    ("ppo", "num_timesteps=-5", "num_timesteps must be an integer >= 1, got -5"),
    ("ppo", "num_timesteps=1e5", "num_timesteps must be an integer >= 1, got 100000.0"),
    ("ppo", "learning_rate=nan", "learning_rate must be a finite number > 0, got 'nan'"),
    ("ppo", "learning_rate=NaN", "learning_rate must be a finite number > 0, got nan"),
    ("ppo", "learning_rate=0", "learning_rate must be a finite number > 0, got 0"),
    ("ppo", "discounting=1.5", "discounting must be a number in (0, 1], got 1.5"),
    ("ppo", "gae_lambda=0", "gae_lambda must be a number in (0, 1], got 0"),
    ("ppo", "entropy_cost=Infinity", "entropy_cost must be a finite number, got inf"),
    ("ppo", "max_grad_norm=-1", "max_grad_norm must be a finite number > 0 or null, got -1"),
    ("ppo", "unroll_length=2.5", "unroll_length must be an integer >= 1, got 2.5"),
    (
      "ppo",
      "normalize_observations=yes",
      "normalize_observations must be true or false, got 'yes'",
    ),
    (
      "ppo",
      "policy_hidden_layer_sizes=5",
      "policy_hidden_layer_sizes must be a list of integers >= 1",
    ),
    ("ppo", "num_envs=3", "must be divisible by num_envs (3)"),
    ("ppo", "nosuch=1", "unknown ppo option(s) ['nosuch']"),
    ("sac", "tau=2", "tau must be a number in (0, 1], got 2"),
    ("sac", "min_replay_size=-1", "min_replay_size must be an integer >= 0, got -1"),
    ("sac", "grad_updates_per_step=0", "grad_updates_per_step must be an integer >= 1, got 0"),
  ],
)
def test_bad_training_options(capsys, algo, item, message):
  fails(capsys, ["train", "--env", "causal_chain", "--algo", algo, "--out", "run", item], message)


def test_every_preset_validates():
  for env, algo, preset in PRESETS:
    kwargs = TrainConfig(env=env, algo=algo, preset=preset).brax_kwargs()
    train_loop.make_config(algo, {"episode_length": 1000, **kwargs})
  for name in envs.names():
    if name.startswith("causal_chain"):
      for algo in ("ppo", "sac"):
        kwargs = TrainConfig(env=name, algo=algo).brax_kwargs()
        train_loop.make_config(algo, {"episode_length": envs.spec(name).episode_length, **kwargs})


_OPTION_NAMES = sorted(set(train_loop.options("ppo")) | set(train_loop.options("sac")))
_VALUES = st.one_of(
  st.integers(-10, 10**7).map(str),
  st.floats(allow_nan=True, allow_infinity=True).map(json.dumps),
  st.sampled_from(
    [
      "true",
      "false",
      "null",
      "nan",
      "NaN",
      "-Infinity",
      "1e6",
      "[]",
      "[32, 32]",
      "[0]",
      '["a"]',
      "{}",
      '{"a": 1}',
      '"x"',
      "",
      " ",
      "1.0",
      "0.5",
      "[1.5]",
      "[[1]]",
    ]
  ),
  st.text(max_size=12),
)
_ITEMS = st.one_of(
  st.tuples(st.sampled_from(_OPTION_NAMES), _VALUES).map("=".join),
  st.tuples(st.text(max_size=8), _VALUES).map("=".join),
  st.text(max_size=12),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(algo=st.sampled_from(["ppo", "sac"]), items=st.lists(_ITEMS, max_size=4))
def test_fuzzed_overrides_parse_or_fail_with_value_error(algo, items):
  try:
    kwargs = parse_overrides(items)
    config = train_loop.make_config(
      algo, {"num_timesteps": 10_000, "episode_length": 100, **kwargs}
    )
  except ValueError:
    event("ValueError")
    return
  event("parsed")
  assert isinstance(config, train_loop.CONFIGS[algo])
  for name in (
    "num_timesteps",
    "num_envs",
    "batch_size",
    "num_evals",
    "num_eval_envs",
    "episode_length",
  ):
    value = getattr(config, name)
    assert isinstance(value, int) and not isinstance(value, bool) and value >= 1, (name, value)
  assert (
    np.isfinite(config.learning_rate) and config.learning_rate > 0 and 0 < config.discounting <= 1
  )


# --- evaluate and sweep -----------------------------------------------------------------------------


@pytest.mark.parametrize(
  "argv, message",
  [
    (["evaluate", "--steps", "0"], "--steps must be an integer >= 1, got 0"),
    (["evaluate", "--steps", "-3"], "--steps must be an integer >= 1, got -3"),
    (["evaluate", "--envs", "0"], "--envs must be an integer >= 2, got 0"),
    (["evaluate", "--envs", "-8"], "--envs must be an integer >= 2, got -8"),
    (["evaluate", "--lambda", "nan"], "--lambda must be a finite number, got nan"),
    (["sweep", "--steps", "0"], "--steps must be an integer >= 1, got 0"),
    (["sweep", "--envs", "1"], "--envs must be an integer >= 2, got 1"),
    (["sweep", "--taus", "1,nan"], "expected comma-separated finite numbers"),
    (["evaluate", "--envs", "8", "--env-chunk", "3"], "divides the envs per arm (8), got 3"),
    (["sweep", "--envs", "8", "--env-chunk", "0"], "divides the envs per arm (8), got 0"),
  ],
)
def test_bad_rollout_options(capsys, argv, message):
  fails(capsys, argv + NO_SUCH_MODELS, message)


def test_eval_config_refuses_zero_steps():
  with pytest.raises(ValueError, match="num_steps >= 1"):
    EvalConfig(num_steps=0)
  with pytest.raises(ValueError, match="num_envs >= 2"):
    EvalConfig(num_envs=-1)
  assert EvalConfig(num_steps=None).num_steps is None


# --- collect ----------------------------------------------------------------------------------------

COLLECT = collect_random("--transitions", "64", "--envs", "4")


def test_collect_refuses_a_directory_as_output(capsys, tmp_path):
  (tmp_path / "adir").mkdir()
  fails(
    capsys,
    COLLECT + ["--out", "adir"],
    "--out adir is a directory; give a file path such as adir/transitions.npz",
  )


def test_collect_refuses_an_output_below_a_file(capsys, tmp_path):
  (tmp_path / "afile").write_text("x")
  fails(capsys, COLLECT + ["--out", "afile/t.npz"], "afile is a file, not a directory")


def test_collect_keeps_an_existing_file_unless_forced(capsys, tmp_path, chain):
  out = tmp_path / "t.npz"
  shutil.copy(chain["data"], out)
  argv = collect_random(
    "--transitions", str(TRANSITIONS), "--envs", str(ENVS), "--seed", "1", "--out", str(out)
  )
  fails(capsys, argv, f"--out {out} exists; pass --force to overwrite it")
  (tmp_path / "u.npz.config.json").write_text("{}")
  fails(capsys, COLLECT + ["--out", "u.npz"], "--out u.npz: u.npz.config.json exists; pass --force")
  assert run_app(app, argv + ["--force"]) == 0
  assert out.read_bytes() != chain["data"].read_bytes()
  assert len(Transitions.load(out)) == TRANSITIONS
  assert storage.read_json(str(out) + ".config.json")["collect"]["seed"] == 1


# --- fit --------------------------------------------------------------------------------------------


def _fit(chain, *extra: str, data: Path | None = None) -> list[str]:
  return [
    "fit",
    "--data",
    str(data or chain["data"]),
    "--graph",
    str(chain["graph"]),
    "--out",
    "fit",
    *extra,
  ]


@pytest.mark.parametrize(
  "command, extra, message",
  [
    ("collect", ["--noise", "nan"], "--noise must be a finite number >= 0, got nan"),
    ("collect", ["--noise", "-0.5"], "--noise must be a finite number >= 0, got -0.5"),
    ("collect", ["--noise", "inf"], "--noise must be a finite number >= 0, got inf"),
    ("collect", ["--transitions", "0"], "--transitions must be an integer >= 1, got 0"),
    ("collect", ["--envs", "0"], "--envs must be an integer >= 1, got 0"),
    ("collect", ["--envs", "-2"], "--envs must be an integer >= 1, got -2"),
    ("collect", ["--gamma", "1.5"], "--gamma must be in [0, 1], got 1.5"),
    ("fit", ["--lr", "nan"], "--lr must be a finite number > 0, got nan"),
    ("fit", ["--lr", "inf"], "--lr must be a finite number > 0, got inf"),
    ("fit", ["--lr", "0"], "--lr must be a finite number > 0, got 0.0"),
    ("fit", ["--lr", "-1e-3"], "--lr must be a finite number > 0, got -0.001"),
    ("fit", ["--epochs", "0"], "--epochs must be an integer >= 1, got 0"),
    ("fit", ["--seeds", "0"], "--seeds must be an integer >= 1, got 0"),
    ("fit", ["--hidden", "-4"], "--hidden must be an integer >= 1, got -4"),
    ("fit", ["--lambda-sparse", "nan"], "--lambda-sparse must be a finite number >= 0, got nan"),
    ("fit", ["--holdout", "nan"], "--holdout must be in (0, 1), got nan"),
    ("fit", ["--train-dtype", "float8"], "train_dtype must be one of"),
  ],
)
def test_bad_collect_and_fit_options(capsys, chain, command, extra, message):
  """Each bad value of a collect or fit option (fit reads the chain's data and graph)."""
  argv = COLLECT + extra + ["--out", "t.npz"] if command == "collect" else _fit(chain, *extra)
  fails(capsys, argv, message, chain["dir"])


def test_fit_refuses_data_of_another_state_size(capsys, tmp_path, chain):
  spec = envs.spec("causal_chain", n_state=8)
  n, rng = 400, np.random.default_rng(0)
  f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
  wide = tmp_path / "wide.npz"
  Transitions(
    obs=f32(n, 8),
    action=f32(n, 4),
    next_obs=f32(n, 8),
    rewards=f32(n, 2),
    done=np.zeros(n, np.float32),
    episode_id=np.arange(n) // 100,
    returns=f32(n, 2),
    spec=spec,
  ).save(wide)
  line = fails(capsys, _fit(chain, data=wide), "does not fit --graph", chain["dir"])
  assert str(wide) in line and str(chain["graph"]) in line
  assert "8 states, 4 actions, 2 rewards vs 6 states, 4 actions, 2 rewards" in line


# --- damaged files ----------------------------------------------------------------------------------


@pytest.fixture
def damaged(tmp_path, chain):
  """{"truncated": the first half of a real dataset, "empty": a 0-byte .npz, "text": a JSON file named .npz}."""
  raw = chain["data"].read_bytes()
  paths = {
    "truncated": tmp_path / "truncated.npz",
    "empty": tmp_path / "empty.npz",
    "text": tmp_path / "text.npz",
  }
  paths["truncated"].write_bytes(raw[: len(raw) // 2])
  paths["empty"].write_bytes(b"")
  paths["text"].write_text('{"not": "an npz"}')
  return paths


@pytest.mark.parametrize("kind", ["truncated", "empty", "text"])
def test_damaged_data_is_named(capsys, chain, damaged, kind):
  path = damaged[kind]
  message = f"{path}: not a readable .npz file (truncated or empty?)"
  fails(capsys, _fit(chain, data=path), message, chain["dir"])
  fails(capsys, ["discover", "--data", str(path), "--out", "graph"], message, chain["dir"])


def test_a_directory_given_as_data(capsys, chain, tmp_path):
  (tmp_path / "adir").mkdir()
  fails(
    capsys, _fit(chain, data=Path("adir")), "adir is a directory, not an .npz file", chain["dir"]
  )


def _fake_run(root: Path, loop_state: bytes, loop_meta: str | None = None) -> Path:
  """An unfinished causal_chain PPO run whose one checkpoint holds `loop_state` as its loop_state.npz."""
  config = TrainConfig(
    env="causal_chain", algo="ppo", num_evals=2, overrides={"num_timesteps": 2048}
  )
  kwargs = {**config.brax_kwargs(), "episode_length": envs.spec("causal_chain").episode_length}
  storage.write_json(root / "config.json", {"train": config, "brax_kwargs": kwargs})
  storage.write_json(root / "spec.json", envs.spec("causal_chain").to_dict())
  ckpt = root / "checkpoints" / f"{1024:012d}"
  ckpt.mkdir(parents=True)
  (ckpt / train_loop.LOOP_STATE).write_bytes(loop_state)
  (ckpt / train_loop.LOOP_META).write_text(
    loop_meta
    if loop_meta is not None
    else json.dumps({"step": 1024, "iteration": 1, "algo": "ppo", "num_leaves": 3, "meta": {}})
  )
  return ckpt


def test_damaged_checkpoint_is_named(tmp_path, chain):
  ckpt = _fake_run(tmp_path / "run", chain["data"].read_bytes()[:500])
  with pytest.raises(ValueError, match="loop_state.npz: not a readable .npz file"):
    train_loop.load_checkpoint(ckpt, program=None)
  (ckpt / train_loop.LOOP_META).write_text('{"step": 10')
  with pytest.raises(ValueError, match="loop_state.json: not a readable JSON file"):
    train_loop.load_checkpoint(ckpt, program=None)


def test_resume_from_a_damaged_checkpoint(capsys, tmp_path):
  ckpt = _fake_run(tmp_path / "run", b"")
  fails(
    capsys,
    ["train", "--resume", "run"],
    f"{ckpt.relative_to(tmp_path) / train_loop.LOOP_STATE}: not a readable .npz file (truncated or empty?)",
  )


# --- unfinished runs, non-finite data, file-system errors -------------------------------------------


@pytest.fixture
def killed_run(tmp_path, write_untrained_run):
  """A run as a killed `c2net train` leaves it: a checkpoint with its loop state, no run.json."""
  run = write_untrained_run("causal_chain", "ppo", tmp_path / "killed")
  ckpt = run / "checkpoints" / f"{0:012d}"
  (ckpt / train_loop.LOOP_STATE).write_bytes(b"")
  (ckpt / train_loop.LOOP_META).write_text("{}")
  return run


@pytest.mark.parametrize(
  "argv",
  [
    ["evaluate", "--ncm", "ncm"],
    ["sweep", "--ncm", "ncm"],
    ["collect", "--transitions", "64", "--envs", "4", "--out", "t.npz"],
  ],
)
def test_the_latest_checkpoint_of_an_unfinished_run_is_not_used_silently(capsys, killed_run, argv):
  line = fails(capsys, argv + ["--policy", str(killed_run)], "is an unfinished training run")
  assert "c2net train --resume" in line and "--step 0" in line


def _with_value(chain, tmp_path: Path, field: str, value: float) -> Path:
  data = Transitions.load(chain["data"])
  arr = getattr(data, field).copy()
  arr[3, 1] = value
  path = tmp_path / f"{field}-{value}.npz"
  import dataclasses

  dataclasses.replace(data, **{field: arr}).save(path)
  return path


@pytest.fixture(scope="module")
def chain_ncm(chain):
  """A small NCM fitted on the chain data through the CLI (its model directory)."""
  out = chain["dir"] / "ncm"
  argv = ["fit", "--data", str(chain["data"]), "--graph", str(chain["graph"]), "--out", str(out)]
  assert run_app(app, argv + ["--epochs", "1", "--hidden", "8"]) == 0
  return out / "gnn"


@pytest.mark.parametrize(
  "field, value", [("obs", np.inf), ("next_obs", np.nan), ("rewards", -np.inf)]
)
def test_non_finite_data_is_refused_by_every_reader(
  capsys, chain, chain_ncm, tmp_path, field, value
):
  path = _with_value(chain, tmp_path, field, value)
  message = f"{path}: 1 non-finite value(s) in {field} (first in row 3 of {TRANSITIONS})"
  fails(capsys, _fit(chain, data=path), message, chain["dir"])
  fails(capsys, ["discover", "--data", str(path), "--out", "graph"], message, chain["dir"])
  fails(capsys, ["distil", "--ncm", str(chain_ncm), "--data", str(path)], message, chain["dir"])


@pytest.mark.parametrize(
  "err",
  [
    OSError(28, "No space left on device", "t.npz"),
    OSError(30, "Read-only file system", "t.npz"),
    OSError(5, "Input/output error"),
  ],
)
def test_file_system_errors_are_one_line_and_leave_the_old_file(capsys, monkeypatch, tmp_path, err):
  """A write that fails (disk full, read-only, I/O) leaves the file that was there byte-identical
  and no temporary file, and the CLI says so in one line."""
  out = tmp_path / "t.npz"
  out.write_bytes(b"an earlier result")

  def no_space(path, data):
    raise err

  monkeypatch.setattr(storage, "atomic_write_bytes", no_space)
  line = fails(capsys, COLLECT + ["--out", str(out), "--force"], err.strerror)
  assert line.endswith("(finished results are kept)")


def test_a_failed_atomic_write_removes_its_temporary_file(monkeypatch, tmp_path):
  out = tmp_path / "x.json"
  out.write_text("old")

  def fail(*a, **k):
    raise OSError(28, "No space left on device")

  monkeypatch.setattr(storage.os, "fsync", fail)
  with pytest.raises(OSError, match="No space left"):
    storage.write_json(out, {"new": 1})
  assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


@pytest.mark.parametrize(
  "argv, message",
  [
    (["train", "--env", "causal_chain", "--devices", "-1"], "--devices must be an integer >= 0"),
    (["train", "--env", "causal_chain", "--devices", "9"], "devices must be an integer in [1, "),
    (COLLECT + ["--devices", "-2"], "--devices must be an integer >= 0"),
    (["pipeline", "--env", "causal_chain", "--devices", "9"], "devices must be an integer in [1, "),
  ],
)
def test_bad_device_counts(capsys, argv, message):
  fails(capsys, argv + ["--out", "out"], message)


def test_train_keeps_checkpoints_it_did_not_write(capsys, tmp_path, write_untrained_run):
  """An --out holding Brax-format checkpoints without c2net loop states (e.g. Brax's own run) or
  files of another program is refused; nothing in it is deleted or changed."""
  foreign = write_untrained_run("causal_chain", "ppo", tmp_path / "brax_run")
  argv = ["train", "--env", "causal_chain", "--out", str(foreign)]
  fails(capsys, argv, "holds checkpoints that are not a resumable c2net run", tmp_path)
  other = tmp_path / "notes"
  other.mkdir()
  (other / "results.csv").write_text("a,b\n")
  argv = ["train", "--env", "causal_chain", "--out", str(other)]
  fails(capsys, argv, "holds files this command did not write (results.csv)", tmp_path)


_NUMBERS = st.one_of(
  st.integers(-(10**12), 10**12).map(str),
  st.floats(allow_nan=True, allow_infinity=True).map(repr),
  st.sampled_from(["nan", "-inf", "1e400", "0x10", "1_000", "", " ", "--", "1,2", "true"]),
  st.text(max_size=8),
)
_NUMERIC = {  # command prefix (whose inputs do not exist), and its numeric options
  "evaluate": (
    ["evaluate", *NO_SUCH_MODELS],
    ["--envs", "--steps", "--lambda", "--tau", "--seed", "--state-refresh", "--devices"],
  ),
  "sweep": (
    ["sweep", *NO_SUCH_MODELS],
    ["--envs", "--steps", "--lambdas", "--taus", "--devices", "--env-chunk"],
  ),
  "fit": (
    ["fit", "--data", "no/such.npz", "--graph", "no/such.json"],
    ["--lr", "--epochs", "--seeds", "--hidden", "--lambda-sparse", "--holdout"],
  ),
  "collect": (
    ["collect", "--policy", "no/such/run"],
    ["--transitions", "--envs", "--noise", "--gamma", "--devices"],
  ),
}


@settings(
  max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
  command=st.sampled_from(sorted(_NUMERIC)),
  picks=st.lists(st.tuples(st.integers(0, 6), _NUMBERS), min_size=1, max_size=3),
)
def test_fuzzed_numeric_options_fail_in_one_line(capsys, tmp_path, command, picks):
  """Any value of any numeric option either is refused in one line or passes to the next check
  (here: inputs that do not exist); never a traceback, never exit 0, nothing written."""
  prefix, options = _NUMERIC[command]
  argv = list(prefix)
  for i, value in picks:
    argv += [options[i % len(options)], value]
  capsys.readouterr()
  before = _snapshot(tmp_path)
  assert run_app(app, argv + ["--out", str(tmp_path / "out")]) == 2, argv
  err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
  assert len(err) == 1 and err[0].startswith("c2net: error: "), (argv, err)
  assert _snapshot(tmp_path) == before


@pytest.mark.parametrize(
  "extra, message",
  [
    (["--test", "bogus"], "discover: unknown test 'bogus'; choose one of fisherz, rff"),
    (["--reward", "nosuch"], "nosuch"),
    (["--mode", "sideways"], "unknown correction mode 'sideways'"),
    (["--eval-envs", "1"], "num_envs >= 2"),
    (["--preset", "huge"], "unknown preset 'huge'"),
    (["--algo", "dqn"], "unknown algo 'dqn'"),
    (["--env-chunk", "7"], "divides the envs per arm (64), got 7"),
    (["--arm-chunk", "0"], "arm_chunk must be an integer >= 1 or null, got 0"),
  ],
)
def test_pipeline_refuses_bad_options_before_training(capsys, extra, message):
  """Options of later stages are checked before the train stage starts (nothing written)."""
  fails(capsys, ["pipeline", "--env", "causal_chain", "--out", "p", *extra], message)
