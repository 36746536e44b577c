"""The pipeline end to end on causal_chain, resuming a run killed during the fit stage, and a killed
train stage continuing from its checkpoint."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from c2net_jax import storage
from c2net_jax.pipeline import PipelineConfig, run_pipeline
from c2net_jax.run_dir import RunDir
from c2net_jax.run_dir import SCHEMA
from helpers import PIPELINE_STAGES, SMALL_PIPELINE as SMALL


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
  out = tmp_path_factory.mktemp("pipeline")
  events = []
  summary = run_pipeline(
    PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **SMALL),
    out,
    progress_fn=lambda stage, event, info: events.append((stage, event)),
  )
  return out, summary, events


def test_pipeline_end_to_end(finished):
  out, summary, events = finished
  for name in (
    "summary.md",
    "summary.json",
    "causal_graph.png",
    "reward_curves.png",
    "lambda_tau_heatmap.png",
    "forward_displacement.png",
    "fall_times.png",
    "raw_vs_corrected.png",
    "pipeline_config.json",
  ):
    assert (out / name).stat().st_size > 0, name
  assert [s for s, e in events if e == "done"] == PIPELINE_STAGES
  # The sweep stage reports each of its two seed sets as it ends.
  assert [e for s, e in events if s == "sweep" and e.endswith("_done")] == [
    "validation_done",
    "heldout_done",
  ]
  assert summary["graph_edges"] > 0
  assert len(summary["grid"]) == 5
  # The causal model's state prediction is scored along both reported arms (Table 1's NRMSE; ~1 = the mean).
  sp = summary["heldout"]["state_prediction"]
  assert 0.0 < sp["baseline"]["nrmse_state"] < 1.0 and 0.0 < sp["treated"]["nrmse_state"] < 2.0
  assert (
    len(list(out.glob("stages/fit-*/scm.npz"))) == 1
    and "next state NRMSE" in (out / "summary.md").read_text()
  )
  assert "held-out" in (out / "summary.md").read_text().lower()
  assert 'class="explanation"' in (out / "report.html").read_text()  # one decision explained
  fit_done = storage.read_json(RunDir(out).stage_dir("fit") / "done.json")
  assert 0 < fit_done["compile_s"] < fit_done["wall_s"] and fit_done["train_s"] > 0
  # The versions that produced the numbers travel with them (the run's and the summary's).
  import jax

  train_run = storage.read_json(next((out / "stages").glob("train-*/run")) / "run.json")
  for record in (summary, train_run):
    assert record["packages"]["jax"] == jax.__version__ and record["packages"]["numpy"]


def test_rerun_skips_everything(finished, monkeypatch):
  out, _, _ = finished
  events = []
  monkeypatch.chdir(
    out.parent
  )  # a relative --out, as in the README's main job (orbax needs absolute paths)
  run_pipeline(
    PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **SMALL),
    out.relative_to(out.parent),
    progress_fn=lambda stage, event, info: events.append((stage, event)),
  )
  assert {e for _, e in events} == {"skipped"}


def test_state_mode_with_distilled_head(finished):
  """state_weights="head" adds stage `head` after fit (train..fit are reused) and the sweep runs mode
  state on the head; the summary carries its held-out fidelity."""
  out, _, _ = finished
  events = []
  config = PipelineConfig.for_preset(
    "causal_chain",
    "ppo",
    "smoke",
    **{**SMALL, "eval.mode": "state", "state_weights": "head", "head.steps": 300},
  )
  summary = run_pipeline(
    config, out, progress_fn=lambda stage, event, info: events.append((stage, event)), force=True
  )
  assert [s for s, e in events if e == "skipped"] == ["train", "collect", "discover", "fit"]
  assert [s for s, e in events if e == "done"] == ["head", "sweep", "report"]
  fid = summary["state_weights"]["fidelity"]
  assert (
    summary["state_weights"]["source"] == "head"
    and fid["rel_error"] < 1.0
    and -1.0 < fid["r2_state"] <= 1.0
  )
  assert "head" in summary["stage_keys"] and "distilled head" in (out / "summary.md").read_text()
  assert len(summary["grid"]) == 5


def test_another_config_is_refused_without_force_and_a_second_writer_is_locked_out(finished):
  """A finished run's directory is not taken over by another config unless forced (nothing is
  written), and while one process holds a run directory a second is refused."""
  out, _, _ = finished
  before = {p: p.read_bytes() for p in (out / "summary.json", out / "pipeline_config.json")}
  other = PipelineConfig.for_preset(
    "causal_chain", "ppo", "smoke", **{**SMALL, "sweep.taus": (9.0,)}
  )
  with pytest.raises(FileExistsError, match="another config"):
    run_pipeline(other, out)
  assert {p: p.read_bytes() for p in before} == before
  with storage.locked(out, "pipeline"):
    code = subprocess.run(
      [
        sys.executable,
        "-m",
        "c2net_jax.cli",
        "pipeline",
        "--env",
        "causal_chain",
        "--out",
        str(out),
      ],
      capture_output=True,
      text=True,
    )
  assert code.returncode == 2 and "another pipeline is writing" in code.stderr
  assert len(code.stderr.strip().splitlines()) == 1, code.stderr


def test_changed_option_reruns_only_downstream(finished, monkeypatch):
  """A changed sweep option reruns sweep and report only; a run packed without figures
  (experiments/gpu/pack_runs.py) gets its graph figure drawn again; `explain=False` (which keys no
  stage) leaves the page's explanation out without computing it."""
  from c2net_jax.report import explain

  def no_explanation(*args, **kwargs):
    raise AssertionError("explain=False computed an explanation")

  monkeypatch.setattr(explain, "page_explanation", no_explanation)
  out, _, _ = finished
  events = []
  for png in out.glob("stages/discover-*/graph.png"):
    png.unlink()
  (out / "causal_graph.png").unlink()
  run_pipeline(
    PipelineConfig.for_preset(
      "causal_chain", "ppo", "smoke", **{**SMALL, "sweep.taus": (0.5, 3.0), "explain": False}
    ),
    out,
    progress_fn=lambda stage, event, info: events.append((stage, event)),
    force=True,
  )
  done = [s for s, e in events if e == "done"]
  skipped = [s for s, e in events if e == "skipped"]
  assert skipped == ["train", "collect", "discover", "fit"] and done == ["sweep", "report"]
  assert (out / "causal_graph.png").stat().st_size > 0
  page = (out / "report.html").read_text()
  assert 'class="explanation"' not in page and "<svg" in page  # the graph, not the explanation
  # A stage records its whole resolved config (every field, defaults too) with the schema version.
  (fit_config,) = [storage.read_json(p) for p in out.glob("stages/fit-*/config.json")]
  assert fit_config["schema"] == SCHEMA and fit_config["ncm"]["train_dtype"] == "float32"


def test_policy_mode_reruns_only_sweep_and_report(finished):
  """The stochastic policy is a sweep option (collect keeps the deterministic one): only the sweep and
  report stages rerun, and the summary says which policy was evaluated."""
  out, deterministic, _ = finished
  events = []
  config = PipelineConfig.for_preset(
    "causal_chain", "ppo", "smoke", **{**SMALL, "eval.policy_mode": "stochastic"}
  )
  stochastic = run_pipeline(
    config, out, progress_fn=lambda stage, event, info: events.append((stage, event)), force=True
  )
  done = [s for s, e in events if e == "done"]
  skipped = [s for s, e in events if e == "skipped"]
  assert skipped == ["train", "collect", "discover", "fit"] and done == ["sweep", "report"]
  old, new = deterministic["stage_keys"], stochastic["stage_keys"]
  assert [s for s in old if old[s] != new[s]] == ["sweep"]  # (the report key follows the sweep key)
  assert (deterministic["policy_mode"], stochastic["policy_mode"]) == (
    "deterministic",
    "stochastic",
  )
  assert stochastic["config"]["eval"]["policy_mode"] == "stochastic"
  assert "Policy evaluated: stochastic" in (out / "summary.md").read_text()
  assert (
    stochastic["heldout"]["return"]["baseline_mean"]
    != deterministic["heldout"]["return"]["baseline_mean"]
  )
  sweep_dir = RunDir(out).stage_dir("sweep")
  assert storage.read_json(sweep_dir / "config.json")["eval"]["policy_mode"] == "stochastic"


def test_a_graph_with_nothing_to_correct_stops_the_run_for_good(finished, tmp_path, monkeypatch):
  """A fit refused because no action reaches a reward writes `stopped.json` (the reason, a result of
  the data) and the error still reaches the caller; a later run of the directory that gets through
  clears it."""
  from c2net_jax.ncm import NoActionRewardPath
  from c2net_jax.pipeline import stages

  src, _, _ = finished
  out = tmp_path / "stopped"
  (out / "stages").mkdir(parents=True)
  for d in (src / "stages").iterdir():
    if d.name.split("-")[0] in ("train", "collect", "discover"):
      os.symlink(d, out / "stages" / d.name)
  reason = "the causal graph has no path from any action to any reward within horizon 1 (here)"

  def refuse(*args, **kwargs):
    raise NoActionRewardPath(reason)

  config = PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **SMALL)
  with monkeypatch.context() as m:
    m.setattr(stages, "fit", refuse)
    with pytest.raises(NoActionRewardPath):
      run_pipeline(config, out)
  assert storage.read_json(RunDir(out).stopped_json) == {"stage": "fit", "error": reason}
  assert not RunDir(out).summary_json.exists()
  for d in (src / "stages").iterdir():  # the fit and sweep a real fit gives; the report reruns
    if not (out / "stages" / d.name).exists() and not d.name.startswith("report-"):
      os.symlink(d, out / "stages" / d.name)
  run_pipeline(config, out)
  assert RunDir(out).summary_json.is_file() and not RunDir(out).stopped_json.exists()


def test_a_sweep_stopped_after_its_validation_groups_resumes_without_transitions(
  finished, tmp_path
):
  """With controls and `arm_chunk`, a sweep stopped after its validation seeds, then resumed with its
  transitions gone (as the GPU queue carries a run), reuses the validation groups and the control
  weightings it drew, and reports what an uninterrupted run reports."""
  import shutil

  src, _, _ = finished
  config = PipelineConfig.for_preset(
    "causal_chain", "ppo", "smoke", **{**SMALL, "controls": True, "arm_chunk": 8}
  )
  runs = {}
  for name in ("whole", "resumed"):
    runs[name] = tmp_path / name
    shutil.copytree(
      src, runs[name], ignore=shutil.ignore_patterns("sweep-*", "report-*", "summary*")
    )
  whole = run_pipeline(config, runs["whole"])

  def stop_after_validation(stage, event, info):
    if (stage, event) == ("sweep", "validation_done"):
      raise _Killed

  with pytest.raises(_Killed):
    run_pipeline(config, runs["resumed"], progress_fn=stop_after_validation)
  sweep = next((runs["resumed"] / "stages").glob("sweep-*"))
  groups = sorted(p.name for p in (sweep / "arms" / "validation").iterdir())
  assert len(groups) >= 2 and (sweep / "weightings.json").is_file()
  assert not (sweep / "arms" / "heldout").exists()
  next((runs["resumed"] / "stages").glob("collect-*/transitions.npz")).unlink()
  heard = []
  resumed = run_pipeline(
    config, runs["resumed"], progress_fn=lambda s, e, i: heard.append((s, e, i))
  )
  (validation,) = [i for s, e, i in heard if (s, e) == ("sweep", "validation_done")]
  assert validation["arms_reused"] == validation["arms"] > 8  # every group, read back
  assert not (sweep / "arms").exists()  # finished: the groups are gone, sweep.json holds the result
  assert resumed["heldout"] == whole["heldout"] and resumed["chosen"] == whole["chosen"]
  a = storage.read_json(sweep / "sweep.json")
  b = storage.read_json(next((runs["whole"] / "stages").glob("sweep-*/sweep.json")))
  assert a["controls"] == b["controls"] and a["grid"] == b["grid"]
  # drawn from the transitions by the first attempt, run again by the second without them
  assert {"regression", "random-graph"} <= set(a["controls"]["controls"])


_CHILD = """
import sys, json
from c2net_jax.pipeline import PipelineConfig, run_pipeline
small = json.loads(sys.argv[2])
small = {k: tuple(v) if isinstance(v, list) else v for k, v in small.items()}
run_pipeline(PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **small), sys.argv[1],
             progress_fn=lambda s, e, i: print(s, e, flush=True))
"""


def test_killed_during_fit_resumes_without_redoing(finished, tmp_path):
  """Start a run in a subprocess, kill it once the fit stage starts, rerun: earlier stages are skipped."""
  src, _, _ = finished
  out = tmp_path / "killed"
  # Reuse the finished train stage so the child reaches `fit` quickly; collect/discover run anew.
  (out / "stages").mkdir(parents=True)
  for d in (src / "stages").iterdir():
    if d.name.startswith("train-"):
      os.symlink(d, out / "stages" / d.name)
  small = {**SMALL, "ncm.epochs": 200, "seed": 0}
  child = subprocess.Popen(
    [sys.executable, "-c", _CHILD, str(out), json.dumps(small)], stdout=subprocess.PIPE, text=True
  )
  deadline = time.time() + 600
  for line in child.stdout:
    if line.strip() == "fit start":
      time.sleep(2.0)
      child.send_signal(signal.SIGKILL)
      break
    assert time.time() < deadline
  child.wait(timeout=60)
  assert child.returncode != 0
  fit_dirs = list((out / "stages").glob("fit-*"))
  assert fit_dirs and not (fit_dirs[0] / "done.json").exists(), "fit must have been interrupted"
  events = []
  run_pipeline(
    PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **{**small, "ncm.epochs": 3}),
    out,
    progress_fn=lambda stage, event, info: events.append((stage, event)),
  )
  skipped = [s for s, e in events if e == "skipped"]
  assert skipped == ["train", "collect", "discover"]
  assert (out / "summary.json").exists()


class _Killed(Exception):
  """Raised from a progress callback: the run stops there, as if killed."""


def test_killed_train_stage_resumes_from_its_checkpoint(finished, tmp_path):
  """Killed after the train stage's first checkpoint, the rerun resumes it: fewer epochs, and the same
  final eval return and curve as the uninterrupted run (in-process, so the compiled loop is reused)."""
  src, _, uninterrupted_events = finished
  out = tmp_path / "killed"
  config = PipelineConfig.for_preset("causal_chain", "ppo", "smoke", **SMALL)
  trained = []

  def kill_in_second_epoch(stage, event, info):
    if stage == "train" and event == "progress" and info["step"] > 0:
      trained.append(info["step"])
      if len(trained) == 2:  # epoch 1's checkpoint is written; epoch 2's is not
        raise _Killed

  with pytest.raises(_Killed):
    run_pipeline(config, out, progress_fn=kill_in_second_epoch)
  (train_dir,) = (out / "stages").glob("train-*")
  assert not (train_dir / "done.json").exists()
  events = []

  def stop_at_collect(stage, event, info):
    events.append((stage, event, info))
    if stage == "collect":
      raise _Killed

  with pytest.raises(_Killed):
    run_pipeline(config, out, progress_fn=stop_at_collect)
  resumed = [i for s, e, i in events if (s, e) == ("train", "resume")]
  assert len(resumed) == 1 and resumed[0]["step"] == trained[0]
  rerun_steps = [i["step"] for s, e, i in events if (s, e) == ("train", "progress")]
  full_steps = sum(1 for s, e in uninterrupted_events if (s, e) == ("train", "progress"))
  assert (
    rerun_steps[0] == trained[1] and len(rerun_steps) == full_steps - 2
  )  # not step 0, not epoch 1
  (full_dir,) = (src / "stages").glob("train-*")
  assert full_dir.name == train_dir.name
  done, full = storage.read_json(train_dir / "done.json"), storage.read_json(full_dir / "done.json")
  assert done["resumed_from_step"] == trained[0] and done["final_step"] == full["final_step"]
  assert done["final_eval_return"] == pytest.approx(full["final_eval_return"], abs=1e-6)
  a, b = (
    storage.read_json(train_dir / "run" / "run.json"),
    storage.read_json(full_dir / "run" / "run.json"),
  )
  assert [s for s, _ in a["eval_curve"]] == [s for s, _ in b["eval_curve"]]
  assert [r for _, r in a["eval_curve"]] == pytest.approx([r for _, r in b["eval_curve"]], abs=1e-6)


def test_snapshot_sweep_cli(finished, tmp_path, capsys):
  """`c2net sweep --snapshots`: the run's under-converged snapshots and its latest checkpoint in one call,
  each with its own choice, and with `--controls` each with its own placebo controls (the same
  episodes); bad snapshot lists are one-line errors."""
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  out, _, _ = finished
  run = next((out / "stages").glob("train-*/run"))
  ncm = next((out / "stages").glob("fit-*/ncm"))
  info = storage.read_json(run / "run.json")
  by_step = {}
  for frac, step in sorted(info["snapshots"].items()):
    by_step.setdefault(step, frac)
  labels = [f for s, f in sorted(by_step.items()) if s != info["final_step"]][:2] + ["latest"]
  assert len(labels) >= 2
  argv = [
    "sweep",
    "--policy",
    str(run),
    "--ncm",
    str(ncm),
    "--envs",
    "8",
    "--steps",
    "40",
    "--lambdas",
    "0.5",
    "--taus",
    "1",
    "--out",
    str(tmp_path / "snaps"),
  ]
  assert run_app(app, argv + ["--snapshots", ",".join(labels)]) == 0
  result = json.loads((tmp_path / "snaps" / "sweep.json").read_text())
  assert [s["label"] for s in result["snapshots"]] == labels
  assert [s["step"] for s in result["snapshots"]] == [info["snapshots"][f] for f in labels[:-1]] + [
    info["final_step"]
  ]
  for s in result["snapshots"]:
    assert len(s["grid"]) == 2 and s["heldout"]["return"]["n"] == 8
  md = (tmp_path / "snaps" / "summary.md").read_text()
  assert all(f"| {label} | " in md for label in labels)
  assert (tmp_path / "snaps" / "raw_vs_corrected.png").exists()
  assert (tmp_path / "snaps" / f"lambda_tau_heatmap_{labels[0]}.png").exists()
  assert (
    run_app(app, argv[:-1] + [str(tmp_path / "latest-first"), "--snapshots", f"latest,{labels[0]}"])
    == 0
  )
  first = json.loads((tmp_path / "latest-first" / "sweep.json").read_text())["snapshots"]
  assert [s["step"] for s in first] == [info["final_step"], info["snapshots"][labels[0]]]
  assert (
    first[0]["heldout"] == result["snapshots"][-1]["heldout"]
  )  # the same policy, the same episodes
  ctl = tmp_path / "controls" / "run"
  both = f"{labels[0]},latest"
  assert run_app(app, argv[:-1] + [str(ctl), "--snapshots", both, "--controls"]) == 0
  with_controls = json.loads((ctl / "sweep.json").read_text())["snapshots"]
  for s, alone in zip(with_controls, [result["snapshots"][0], result["snapshots"][-1]]):
    for key in ("baseline_mean", "treated_mean"):
      assert s["heldout"]["return"][key] == pytest.approx(alone["heldout"]["return"][key], rel=1e-5)
    assert "negated" in s["controls"]["controls"] and s["controls"]["verdict"]["sentence"]
  md = (ctl / "summary.md").read_text()
  assert f"## Placebo controls, snapshot {labels[0]}" in md and "snapshot latest" in md
  sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
  import snapshot_sweeps

  rows = [r for r in snapshot_sweeps.table(ctl.parent).splitlines() if r.startswith("| run |")][1:]
  assert len(rows) == 2 and not any(r.endswith("| not run |") for r in rows), rows
  capsys.readouterr()
  for extra, message in (
    (["--snapshots", "latest", "--step", labels[0]], "--step and --snapshots are exclusive"),
    (["--snapshots", f"{labels[0]},{labels[0]}"], "distinct"),
    (["--snapshots", f"{labels[0]},0.123"], "no snapshot '0.123'"),
  ):
    assert run_app(app, argv + ["--force"] + extra) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("c2net: error: ") and message in err and len(err.splitlines()) == 1, err


def test_snapshot_sweeps_script(finished, tmp_path, capsys):
  """experiments/snapshot_sweeps.py re-evaluates a finished pipeline run's snapshots with its own NCM,
  eval settings and grid, and tables them; a rerun does not sweep again."""
  sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
  import snapshot_sweeps

  out, summary, _ = finished
  frac = sorted(
    storage.read_json(next((out / "stages").glob("train-*/run")) / "run.json")["snapshots"]
  )[0]
  args = [str(out), "--results", str(tmp_path), "--snapshots", f"{frac},latest", "--eval-envs", "8"]
  snapshot_sweeps.main(args)
  result = storage.read_json(tmp_path / out.name / "sweep.json")
  assert [s["label"] for s in result["snapshots"]] == [frac, "latest"]
  assert result["config"]["num_steps"] == summary["config"]["eval"]["num_steps"]
  assert [(g["lam"], g["tau"]) for g in result["snapshots"][1]["grid"]] == [
    (g["lam"], g["tau"]) for g in summary["grid"]
  ]
  assert "state_prediction" in result["snapshots"][0]["heldout"]  # the run's transitions were used
  table = (tmp_path / "table.md").read_text()
  assert table.count(f"| {out.name} |") == 2
  mtime = (tmp_path / out.name / "sweep.json").stat().st_mtime
  snapshot_sweeps.main(args)
  assert (tmp_path / out.name / "sweep.json").stat().st_mtime == mtime


GOLDEN = Path(__file__).parent / "data" / "causal_chain_pipeline_summary.json"


def _summary_numbers(summary):
  """The numbers a user reads off a pipeline run: its baseline, graph, chosen arm, grid, held-out."""
  heldout = summary["heldout"]["return"]
  return {
    "baseline_final_return": summary["baseline_final_return"],
    "graph_edges": summary["graph_edges"],
    "chosen": {k: summary["chosen"][k] for k in ("lam", "tau")},
    "grid": [[g["lam"], g["tau"], g["val_mean"], g["heldout_mean"]] for g in summary["grid"]],
    "heldout_return": {k: v for k, v in heldout.items() if isinstance(v, (int, float))},
  }


REL = 3e-5  # the fixture's tolerance across machines (measured: the test's docstring)


@pytest.mark.crossmachine
def test_summary_matches_recorded_fixture(finished):
  """The causal_chain pipeline gives the numbers recorded in tests/data before the code was
  reorganised (C2NET_RECORD_GOLDEN=1 rewrites the file after a deliberate change of results).

  The fixture was recorded on another machine, so the numbers agree within a tolerance: under four
  XLA:CPU instruction sets here (`python benchmarks/pipeline_fixture_isa.py`,
  benchmarks/results/pipeline_fixture_isa_cpu.json) the graph and the chosen arm were the same and
  the held-out statistics within 9.4e-6 (relative, SSE4.2's variance change), the grid within
  6.7e-7 and the baseline's return within 5.4e-7; REL is about 3x the largest."""
  _, summary, _ = finished
  got = _summary_numbers(summary)
  if os.environ.get("C2NET_RECORD_GOLDEN") == "1":
    storage.write_json(GOLDEN, got)
  want = storage.read_json(GOLDEN)
  assert got["graph_edges"] == want["graph_edges"] and got["chosen"] == want["chosen"]
  assert set(got["heldout_return"]) == set(want["heldout_return"])
  for k, v in want["heldout_return"].items():
    assert got["heldout_return"][k] == pytest.approx(v, rel=REL, abs=1e-6), k
  assert got["baseline_final_return"] == pytest.approx(want["baseline_final_return"], rel=REL)
  assert len(got["grid"]) == len(want["grid"])
  for g, w in zip(got["grid"], want["grid"]):
    assert g == pytest.approx(w, rel=REL, abs=1e-6)


def test_config_refuses_a_non_boolean_explain():
  with pytest.raises(ValueError, match="explain must be true or false, got 'no'"):
    PipelineConfig.for_preset("causal_chain", "ppo", "smoke", explain="no")
