"""The `c2net` command line: help, the registry listing, and one-line errors with exit code 2."""

import pytest

import envs
from c2net_jax.cli import app
from c2net_jax.cli.common import run_app
from helpers import NO_SUCH_MODELS

COMMANDS = (
  "envs",
  "train",
  "collect",
  "discover",
  "fit",
  "distil",
  "evaluate",
  "sweep",
  "pipeline",
  "render",
)


def test_help_lists_every_stage(capsys):
  assert run_app(app, ["--help"]) == 0
  out = capsys.readouterr().out
  for command in COMMANDS:
    assert command in out, command


def test_envs_lists_the_registry(capsys):
  assert run_app(app, ["envs"]) == 0
  out = capsys.readouterr().out
  for name in envs.names():
    assert name in out, name


@pytest.mark.parametrize(
  "argv, message",
  [
    (["envs", "nope"], "unknown env 'nope'; known envs: "),
    (["pipeline", "--env", "nope"], "unknown env 'nope'"),
    (
      ["pipeline", "--env", "hopper", "--eval-envs", "0"],
      "evaluate needs num_envs >= 2",
    ),
    (["train", "--resume", "no/such/run"], "no/such/run"),
    (
      ["pipeline", "--env", "causal_chain", "--policy-mode", "greedy"],
      "unknown policy mode 'greedy'; policy modes: deterministic, stochastic",
    ),
    (["evaluate", *NO_SUCH_MODELS, "--policy-mode", "greedy"], "unknown policy mode"),
    (["sweep", *NO_SUCH_MODELS, "--policy-mode", "greedy"], "unknown policy mode"),
    (["sweep", *NO_SUCH_MODELS, "--arm-chunk", "0"], "--arm-chunk must be"),
    (
      ["sweep", *NO_SUCH_MODELS, "--arm-chunk", "2", "--snapshots", "0.5,latest"],
      "--arm-chunk sweeps one policy",
    ),
    (
      ["pipeline", "--env", "causal_chain", "--state-weights", "head"],
      "state_weights='head' applies to mode 'state' only",
    ),
    (
      ["pipeline", "--env", "causal_chain", "--mode", "state", "--state-weights", "mlp"],
      "unknown state_weights 'mlp'",
    ),
    (["evaluate", *NO_SUCH_MODELS, "--head", "h"], "--head applies to mode state only"),
    (
      ["distil", "--ncm", "no/such/ncm", "--data", "d.npz", "--hidden", "a,b"],
      "--hidden expects comma-separated integers",
    ),
    (["distil", "--ncm", "no/such/ncm", "--data", "d.npz"], "no fitted NCM in no/such/ncm"),
    (["train", "--env", "causal_chain", "--seeds", "0,0"], "two or more different seeds"),
    (["train", "--env", "causal_chain", "--seeds", "0,x"], "comma-separated integers"),
    (["train", "--env", "causal_chain", "--seeds", "0,1", "--devices", "2"], "one device"),
    (["train", "--env", "causal_chain", "--seeds", "0,1", "--out", "r"], "--out must hold {seed}"),
    (["train", "--env", "causal_chain", "--seeds", "0,1", "--resume", "r"], "--resume continues"),
    (["train", "--env", "causal_chain", "env.colour=1"], "unknown env option 'colour'"),
    (["train", "--env", "causal_chain", "env.noise_std=x"], "noise_std takes a float"),
    (["train", "--env", "causal_chain", "env.nonlinear=1"], "nonlinear takes a bool"),
    (["train", "--env", "causal_chain", "env.episode_length=50"], "give episode_length=50 too"),
  ],
)
def test_user_errors_are_one_line_and_exit_2(capsys, argv, message):
  assert run_app(app, argv) == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith("c2net: error: ") and message in err and len(err.splitlines()) == 1, err


def test_finished_results_are_not_overwritten_without_force(tmp_path, chain_data, capsys):
  """discover, fit, evaluate, sweep and explain refuse an --out holding their previous result
  (before any work: the file is byte-identical afterwards); --force overwrites."""
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  data = chain_data.save(tmp_path / "t.npz")
  argv = ["discover", "--data", str(data), "--out", str(tmp_path / "g")]
  assert run_app(app, argv) == 0
  before = (tmp_path / "g" / "graph.json").read_bytes()
  capsys.readouterr()
  assert run_app(app, argv + ["--threshold", "0.5"]) == 2
  err = capsys.readouterr().err.strip()
  assert "already holds graph.json" in err and "--force" in err and len(err.splitlines()) == 1
  assert (tmp_path / "g" / "graph.json").read_bytes() == before
  assert run_app(app, argv + ["--threshold", "0.5", "--force"]) == 0
  assert (tmp_path / "g" / "graph.json").read_bytes() != before
  for command, marker in (
    (["fit", "--data", str(data), "--graph", str(tmp_path / "g" / "graph.json")], "table.json"),
    (["evaluate", "--policy", "p", "--ncm", "n"], "evaluation.json"),
    (["sweep", "--policy", "p", "--ncm", "n"], "sweep.json"),
  ):
    out = tmp_path / command[0]
    out.mkdir()
    (out / marker).write_text("{}")
    assert run_app(app, command + ["--out", str(out)]) == 2
    assert f"already holds {marker}" in capsys.readouterr().err
    assert (out / marker).read_text() == "{}"


def test_config_from_takes_the_options_named_after_fields():
  import dataclasses

  from c2net_jax.cli.common import config_from

  @dataclasses.dataclass(frozen=True)
  class C:
    a: int = 1
    b: int = 2

  assert config_from(C, {"a": 5, "out": "x"}) == C(a=5)  # other options are not fields
  assert config_from(C, {"a": 5, "b": 6}, b=7) == C(a=5, b=7)  # given replaces


@pytest.mark.parametrize(
  "command, config, fields",
  [
    ("video", "c2net_jax.report.video.episode:VideoConfig", None),
    (
      "fit",
      "c2net_jax.ncm:NCMConfig",
      ("hidden", "layers", "horizon", "epochs", "batch_size", "lr", "lambda_sparse", "seed"),
    ),
    (
      "train",
      "c2net_jax.training.config:TrainConfig",
      ("env", "algo", "preset", "seed", "num_evals", "eval_every", "checkpoint_every"),
    ),
  ],
)
def test_commands_name_their_options_after_the_config_fields(command, config, fields):
  """The commands build their config with `config_from`: an option renamed away from its field
  would be dropped silently, so each field the command sets must still be one of its parameters."""
  import dataclasses
  import importlib

  import typer.main

  module, name = config.split(":")
  cls = getattr(importlib.import_module(module), name)
  click_command = typer.main.get_command(app).commands[command]
  params = {p.name for p in click_command.params}
  wanted = set(fields or (f.name for f in dataclasses.fields(cls)))
  assert wanted <= {f.name for f in dataclasses.fields(cls)}
  assert wanted <= params, wanted - params
