"""The job queue end to end on a tiny job list: a first run trains part of a causal_chain PPO job
(stopped at its time limit, carried as a portable state) and runs a command job; its archives land
in a clean checkout; a second run there resumes the training job from the landed state, finishes it
and exports its compact baseline."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from c2net_jax import jobqueue, storage
from c2net_jax.training.policy import load_policy

JOBS = [
  {
    "id": "cc-ppo",
    "train": {
      "env": "causal_chain",
      "algo": "ppo",
      "preset": "smoke",
      "num_evals": 3,
      "overrides": {"num_timesteps": 40_000},
      "env_overrides": {"noise_std": 0.05},
    },
    "baseline": "baselines/cc-ppo",
    "min_s": 30,
  },
  {"id": "held", "command": ["false"], "hold": "waits for something", "min_s": 1},
  {"id": "later", "command": ["false"], "after": ["held"], "min_s": 1},
  {
    "id": "hello",
    "command": ["python3", "-c", "open('res/hello.json', 'w').write('{\"ok\": 1}')"],
    "results": ["res/*.json"],
    "min_s": 1,
  },
]


def _checkout(path):
  (path / "res").mkdir(parents=True)
  (path / "jobs.json").write_text(json.dumps(JOBS))
  return path


def test_queue_resumes_from_landed_state_and_finishes(tmp_path, monkeypatch):
  host, repo = _checkout(tmp_path / "host"), _checkout(tmp_path / "repo")
  # First run: training stops after its first epoch (a fresh run always trains one), as all but
  # a second of the time is kept for export.
  monkeypatch.setattr(jobqueue, "EXPORT_S", 299.0)  # --time-limit 1
  first = jobqueue.run("jobs.json", 330, tmp_path / "out1", root=host)
  by_id = {a["id"]: a for a in first["attempts"]}
  assert set(by_id) == {"cc-ppo", "hello"}  # the held job, and the one after it, are skipped
  assert by_id["hello"]["finished"] and not by_id["cc-ppo"].get("finished")
  step = by_id["cc-ppo"]["to_step"]
  assert 0 < step < 40_000
  assert sorted(p.name for p in (tmp_path / "out1").iterdir()) == [
    "cc-ppo.tgz",
    "hello.tgz",
    "queue.json",
    "queue.log",
  ]
  landed = jobqueue.land(tmp_path / "out1", root=repo)
  assert "res/hello.json" in landed and "experiments/gpu/state/cc-ppo" in landed
  assert json.loads((repo / "res" / "hello.json").read_text()) == {"ok": 1}
  state = repo / "experiments/gpu/state/cc-ppo"
  assert (state / "run" / "checkpoints" / f"{step:012d}" / "portable_state.npz").is_file()
  assert not list(state.rglob("loop_state.npz"))

  # Second run, in the checkout the archives landed in: resumes, finishes, exports.
  shutil.rmtree(host)
  monkeypatch.setattr(jobqueue, "EXPORT_S", 30.0)
  second = jobqueue.run("jobs.json", 400, tmp_path / "out2", root=repo)
  (attempt,) = second["attempts"]
  assert attempt["id"] == "cc-ppo" and attempt["from_step"] == step and attempt["finished"]
  jobqueue.land(tmp_path / "out2", root=repo)
  status = storage.read_json(state / "status.json")
  assert status["done"] and [a["from_step"] for a in status["attempts"]] == [0, step]
  assert status["device_s"] == pytest.approx(sum(a["wall_s"] for a in status["attempts"]))
  assert not (state / "run").exists()  # finished: only the record stays
  baseline = repo / "baselines" / "cc-ppo"
  run = storage.read_json(baseline / "run.json")
  assert run["env_states_drawn_at"] == [step] and run["final_step"] >= 40_000
  assert storage.read_json(baseline / "config.json")["train"]["env_overrides"] == {
    "noise_std": 0.05
  }
  load_policy(baseline)
  table = jobqueue.status_table("jobs.json", root=repo)
  assert "| cc-ppo | yes |" in table and "| held | held |" in table and "| hello | yes |" in table


@pytest.mark.parametrize(
  "jobs, message",
  [
    ([], "non-empty JSON list"),
    ([{"id": "a", "train": {"env": "x"}}], "needs env, algo and preset"),
    ([{"id": "a", "command": ["x"]}, {"id": "a", "command": ["y"]}], "ids repeat"),
    ([{"id": "a/b", "command": ["x"]}], "may hold only"),
    ([{"id": "a", "command": ["x"], "train": {}}], "exactly one of"),
    ([{"id": "a", "command": ["x"], "min_s": -1}], "min_s must be"),
    ([{"id": "a", "command": ["x"], "colour": 1}], "unknown keys"),
    ([{"id": "a", "pipeline": ["--env", "hopper"]}], "names its 'results_dir'"),
    ([{"id": "a", "command": ["x"], "after": ["b"]}, {"id": "b", "command": ["x"]}], "not earlier"),
    ([{"id": "a", "pipeline": ["--out", "x"], "results_dir": "r"}], "no --out of its own"),
    ([dict(JOBS[0], train={**JOBS[0]["train"], "env_overrides": [1]})], "'env_overrides' is an"),
    ([dict(JOBS[0], train={**JOBS[0]["train"], "seeds": [1, 1]})], "two or more different"),
    ([dict(JOBS[0], train={**JOBS[0]["train"], "seeds": [1, 2], "seed": 1})], "in place of"),
    ([dict(JOBS[0], train={**JOBS[0]["train"], "seeds": [1, 2]})], "'baseline' holds {seed}"),
    ([{"id": "a", "command": ["x"], "reuse": "b"}], "'reuse' names an earlier pipeline job"),
    ([{"id": "a", "command": ["x"], "reuse_min_s": 60}], "'reuse_min_s' needs 'reuse'"),
    ([{"id": "a", "command": ["x"], "xla_flags": "-O2"}], "'xla_flags' is a string of XLA flags"),
    ([{"id": "a", "command": ["x"], "xla_flags": ""}], "'xla_flags' is a string of XLA flags"),
    (
      [
        {"id": "a", "command": ["x"]},
        {"id": "b", "pipeline": ["--env", "x"], "results_dir": "r", "reuse": "a"},
      ],
      "not an earlier pipeline job",
    ),
  ],
)
def test_bad_job_lists_are_refused(tmp_path, jobs, message):
  path = tmp_path / "jobs.json"
  path.write_text(json.dumps(jobs))
  with pytest.raises(ValueError, match=message):
    jobqueue.read_jobs(path)


def test_train_argv_passes_env_overrides_as_env_keys():
  """A train job's `overrides` and `env_overrides` reach `c2net train` as key=value and
  env.key=value (JSON values)."""
  job = jobqueue.Job.from_dict(JOBS[0], "jobs.json")
  argv = jobqueue._train_argv(job, Path("r"))
  assert argv[-2:] == ["num_timesteps=40000", "env.noise_std=0.05"]
  assert argv[argv.index("--out") + 1] == "r"


SEEDS_JOB = {
  "id": "cc-ppo-seeds",
  "train": {
    "env": "causal_chain",
    "algo": "ppo",
    "preset": "smoke",
    "num_evals": 3,
    "seeds": [1, 2],
    "overrides": {"num_timesteps": 40_000},
  },
  "baseline": "baselines/cc-ppo-s{seed}",
  "min_s": 30,
}


def test_stacked_seeds_job_resumes_side_by_side_and_exports_each_seed(tmp_path, monkeypatch):
  """A job of seeds 1 and 2 trains them side by side (`--seeds`), stops at its time limit with
  each seed's portable state carried in STATE/<id>/s<seed>/run, resumes them side by side in the
  checkout its archive landed in, and exports each seed's baseline; status.json keeps each seed's
  step, the job's step is the least of them."""
  repo = tmp_path / "repo"
  repo.mkdir()
  (repo / "jobs.json").write_text(json.dumps([SEEDS_JOB]))
  argv = jobqueue._train_argv(
    jobqueue.Job.from_dict(SEEDS_JOB, "jobs.json"), Path("w/s{seed}"), [1, 2]
  )
  assert argv[argv.index("--seeds") + 1] == "1,2" and "--seed" not in argv
  monkeypatch.setattr(jobqueue, "EXPORT_S", 299.0)  # --time-limit 1: one epoch
  (first,) = jobqueue.run("jobs.json", 330, tmp_path / "out1", root=repo)["attempts"]
  step = first["to_step"]
  assert 0 < step < 40_000 and not first["finished"] and first["seeds"]["1"]["to_step"] == step
  shutil.rmtree(repo / "experiments")
  jobqueue.land(tmp_path / "out1", root=repo)
  state = repo / "experiments/gpu/state/cc-ppo-seeds"
  for s in (1, 2):
    assert (
      state / f"s{s}" / "run" / "checkpoints" / f"{step:012d}" / "portable_state.npz"
    ).is_file()
  assert storage.read_json(state / "status.json")["seeds"]["2"] == {"step": step, "done": False}
  assert "least of 2 seeds; 0 done" in jobqueue.status_table("jobs.json", root=repo)

  monkeypatch.setattr(jobqueue, "EXPORT_S", 30.0)
  (second,) = jobqueue.run("jobs.json", 400, tmp_path / "out2", root=repo)["attempts"]
  assert second["from_step"] == step and second["finished"], second
  shutil.rmtree(repo / "baselines", ignore_errors=True)
  jobqueue.land(tmp_path / "out2", root=repo)
  status = storage.read_json(state / "status.json")
  assert status["done"] and status["step"] >= 40_000
  assert not list(state.glob("s*/run"))
  for s in (1, 2):
    run = storage.read_json(repo / "baselines" / f"cc-ppo-s{s}" / "run.json")
    assert run["seed"] == s and run["seeds_trained_together"] == [1, 2]
    assert run["env_states_drawn_at"] == [step]
    load_policy(repo / "baselines" / f"cc-ppo-s{s}")


def test_an_archive_over_the_file_limit_comes_back_in_parts_and_lands_whole(tmp_path, monkeypatch):
  host, repo = tmp_path / "host", tmp_path / "repo"
  (host / "res").mkdir(parents=True)
  (repo / "res").mkdir(parents=True)
  payload = np.random.default_rng(0).bytes(300_000)  # incompressible: the archive is as large
  (host / "payload.bin").write_bytes(payload)
  jobs = [
    {
      "id": "big",
      "command": ["python3", "-c", "import shutil; shutil.copy('payload.bin', 'res/big.bin')"],
      "results": ["res/*.bin"],
      "min_s": 1,
    }
  ]
  (host / "jobs.json").write_text(json.dumps(jobs))
  monkeypatch.setattr(jobqueue, "MAX_FILE_BYTES", 128 * 1024)
  jobqueue.run("jobs.json", 60, tmp_path / "out", root=host)
  parts = sorted(p.name for p in (tmp_path / "out").glob("big.tgz*"))
  assert parts == ["big.tgz.part00", "big.tgz.part01", "big.tgz.part02"]
  assert all((tmp_path / "out" / p).stat().st_size <= 128 * 1024 for p in parts)
  assert "res/big.bin" in jobqueue.land(tmp_path / "out", root=repo)
  assert (repo / "res" / "big.bin").read_bytes() == payload
  (tmp_path / "out" / "big.tgz.part01").unlink()
  with pytest.raises(ValueError, match="parts 00, 02; expected 00 to 01"):
    jobqueue.land(tmp_path / "out", root=repo)


def test_only_runs_the_named_jobs_and_refuses_an_unknown_id(tmp_path):
  host = _checkout(tmp_path / "host")
  record = jobqueue.run("jobs.json", 60, tmp_path / "out", root=host, only=("hello",))
  assert [a["id"] for a in record["attempts"]] == ["hello"]  # cc-ppo, first in the list, waits
  with pytest.raises(ValueError, match="no job nope"):
    jobqueue.run("jobs.json", 60, tmp_path / "out", root=host, only=("nope",))


@pytest.mark.parametrize("fitted,drawn", [(False, False), (True, False), (True, True)])
def test_a_stopped_pipeline_job_is_carried_without_its_transitions(
  tmp_path, monkeypatch, fitted, drawn
):
  """What a pipeline job stopped at its time limit carries to the next run: never the transitions;
  before the NCM is fitted, or before the sweep has drawn its controls (two are fitted on the
  transitions), not the collect, discover and fit stages either (rerun); once drawn, the sweep's
  finished arm groups and control weightings."""
  root = tmp_path / "repo"
  root.mkdir()
  args = ["--env", "causal_chain", "--controls"]
  jobs = [{"id": "p", "pipeline": args, "results_dir": "res/p", "min_s": 1}]
  (root / "jobs.json").write_text(json.dumps(jobs))

  def stopped_pipeline(argv, seconds, log, cwd, xla_flags=None):
    run = Path(argv[argv.index("--out") + 1])
    stages = {
      "collect-a": ["transitions.npz", "done.json"],
      "discover-b": ["graph.json", "done.json"],
    }
    stages["fit-c"] = ["ncm/ncm.npz"] + (["done.json"] if fitted else [])
    if drawn:
      stages["sweep-d"] = ["weightings.json", "arms/validation/arms-0000-0016.npz"]
    for stage, files in stages.items():
      for f in files:
        (run / "stages" / stage / f).parent.mkdir(parents=True, exist_ok=True)
        (run / "stages" / stage / f).write_text("x")
    return 124

  monkeypatch.setattr(jobqueue, "_call", stopped_pipeline)
  jobqueue.run("jobs.json", 100, tmp_path / "out", root=root)
  carried = root / "experiments/gpu/state/p/run/stages"
  kept = sorted(str(p.relative_to(carried)) for p in carried.rglob("*") if p.is_file())
  if drawn:
    assert kept == [
      "collect-a/done.json",
      "discover-b/done.json",
      "discover-b/graph.json",
      "fit-c/done.json",
      "fit-c/ncm/ncm.npz",
      "sweep-d/arms/validation/arms-0000-0016.npz",
      "sweep-d/weightings.json",
    ]
  else:
    assert kept == []  # collect, discover and the fit run again
  status = storage.read_json(root / "experiments/gpu/state/p/status.json")
  assert not status["done"] and status["attempts"][0]["rc"] == 124


def test_a_pipeline_with_nothing_to_correct_is_done_as_stopped_and_not_retried(
  tmp_path, monkeypatch
):
  """A pipeline job whose run stops for good (exit code 2 with the run's `stopped.json`: its graph
  leaves no action a path to a reward) is done, its reason in the status and `stopped.json` among
  its results; the next run does not try it again. An exit code 2 without `stopped.json` (say, a
  policy not landed yet) is an ordinary failure, tried again."""
  root = tmp_path / "repo"
  root.mkdir()
  keep = ["summary.json", "stages/*/done.json"]
  jobs = [
    {"id": "p", "pipeline": ["--env", "causal_chain"], "results_dir": "res/p", "keep": keep},
    {"id": "q", "pipeline": ["--env", "causal_chain"], "results_dir": "res/q", "keep": keep},
  ]
  (root / "jobs.json").write_text(json.dumps(jobs))
  calls = []

  def pipeline(argv, seconds, log, cwd, xla_flags=None):
    run = Path(argv[argv.index("--out") + 1])
    calls.append(run.name)
    for stage in ("collect-a", "discover-b"):
      (run / "stages" / stage).mkdir(parents=True)
      (run / "stages" / stage / "done.json").write_text("{}")
    if run.name == "p":
      storage.write_json(run / "stopped.json", {"stage": "fit", "error": "no path (here)"})
    return 2

  monkeypatch.setattr(jobqueue, "_call", pipeline)
  for out in ("out1", "out2"):
    jobqueue.run("jobs.json", 1000, tmp_path / out, root=root)
  assert calls == ["p", "q", "q"]
  p = storage.read_json(root / "experiments/gpu/state/p/status.json")
  assert p["done"] and p["stopped"] == "no path (here)" and len(p["attempts"]) == 1
  kept = sorted(
    str(f.relative_to(root / "res/p")) for f in (root / "res/p").rglob("*") if f.is_file()
  )
  assert kept == ["stages/collect-a/done.json", "stages/discover-b/done.json", "stopped.json"]
  q = storage.read_json(root / "experiments/gpu/state/q/status.json")
  assert not q["done"] and "stopped" not in q and not (root / "res/q").exists()
  rows = {
    line.split("|")[1].strip(): line.split("|")[2].strip()
    for line in jobqueue.status_table("jobs.json", root=root).splitlines()[2:]
  }
  assert rows == {"p": "stopped", "q": "no"}


def test_a_pipeline_job_reuses_the_stages_another_finished_in_this_run(tmp_path, monkeypatch):
  """A pipeline job with "reuse" starts from the run directory the named job left on this machine
  (its train, collect, discover and fit stages, transitions included; not its sweep, report or
  summary); with no such directory (another machine, or one without its transitions) it starts
  from nothing."""
  root = tmp_path / "repo"
  root.mkdir()
  keep = ["summary.json"]
  jobs = [
    {"id": "det", "pipeline": ["--env", "causal_chain"], "results_dir": "res/det", "keep": keep},
    {
      "id": "sto",
      "pipeline": ["--env", "causal_chain", "--policy-mode", "stochastic"],
      "results_dir": "res/sto",
      "keep": keep,
      "reuse": "det",
    },
  ]
  (root / "jobs.json").write_text(json.dumps(jobs))
  seen = {}

  def pipeline(argv, seconds, log, cwd, xla_flags=None):
    run = Path(argv[argv.index("--out") + 1])
    seen[run.name] = sorted(str(p.relative_to(run)) for p in run.rglob("*") if p.is_file())
    files = ["collect-a/transitions.npz", "collect-a/done.json", "fit-b/done.json"]
    files += [f"sweep-{run.name}/done.json", "report-c/done.json"]
    for f in files:
      (run / "stages" / f).parent.mkdir(parents=True, exist_ok=True)
      (run / "stages" / f).write_text("x")
    (run / "summary.json").write_text("{}")
    return 0

  monkeypatch.setattr(jobqueue, "_call", pipeline)
  record = jobqueue.run("jobs.json", 1000, tmp_path / "out", root=root)
  assert seen == {
    "det": [],
    "sto": [
      "stages/collect-a/done.json",
      "stages/collect-a/transitions.npz",
      "stages/fit-b/done.json",
    ],
  }
  assert [a.get("reused") for a in record["attempts"]] == [None, "det"]
  # Another machine: the stochastic job alone, without the deterministic run's directory.
  shutil.rmtree(root / "runs/queue")
  (root / "experiments/gpu/state/sto/status.json").unlink()
  record = jobqueue.run("jobs.json", 1000, tmp_path / "out2", root=root)
  assert seen["sto"] == [] and "reused" not in record["attempts"][0]
  # "reuse_min_s": the time a start from the reused stages needs, in place of min_s.
  jobs[1] |= {"min_s": 5000, "reuse_min_s": 100}
  (root / "jobs.json").write_text(json.dumps(jobs))
  for name in ("det", "sto"):
    (root / f"experiments/gpu/state/{name}/status.json").unlink()
  shutil.rmtree(root / "runs/queue")
  record = jobqueue.run("jobs.json", 1000, tmp_path / "out3", root=root)
  assert [a.get("reused") for a in record["attempts"]] == [None, "det"]
  shutil.rmtree(root / "runs/queue")
  (root / "experiments/gpu/state/sto/status.json").unlink()
  record = jobqueue.run("jobs.json", 1000, tmp_path / "out4", root=root)
  assert record["attempts"] == []  # without them it needs its min_s
  log = (tmp_path / "out4/queue.log").read_text()
  assert "sto: " in log and "it needs 5000" in log


def test_a_job_failing_three_times_in_a_row_is_skipped_until_retried(tmp_path):
  """A job whose last three attempts failed (an exit code other than 0 or a time limit's 124) is
  skipped, with its exit code in the log and "failed" in the status table; `retry` tries it again.
  A failure's count starts over after an attempt that did not fail."""
  root = tmp_path / "repo"
  root.mkdir()
  jobs = [{"id": "bad", "command": ["python3", "-c", "raise SystemExit(3)"], "min_s": 1}]
  (root / "jobs.json").write_text(json.dumps(jobs))
  for i in range(4):
    jobqueue.run("jobs.json", 100, tmp_path / f"out{i}", root=root)
  status = storage.read_json(root / "experiments/gpu/state/bad/status.json")
  assert [a["rc"] for a in status["attempts"]] == [3, 3, 3]
  assert jobqueue.failures(status) == (3, 3)
  assert "its last 3 attempts failed (exit code 3" in (tmp_path / "out3/queue.log").read_text()
  assert "| bad | failed 3 times |" in jobqueue.status_table("jobs.json", root=root)
  jobqueue.run("jobs.json", 100, tmp_path / "out4", root=root, retry=True)
  status = storage.read_json(root / "experiments/gpu/state/bad/status.json")
  assert len(status["attempts"]) == 4
  timed_out = {"attempts": [{"rc": 3}, {"rc": 124}, {"rc": 3}, {"train_rc": 1}]}
  assert jobqueue.failures(timed_out) == (2, 1)


def test_committed_queue_pipelines_wait_for_the_training_of_their_policy():
  """experiments/gpu/queue.json: each training job writes baselines no other job writes, and each
  pipeline job correcting a policy the queue trains waits (`after`) for the job that trains it."""
  root = Path(__file__).resolve().parents[1]
  jobs = jobqueue.read_jobs(root / "experiments/gpu/queue.json")
  trained: dict[str, str] = {}
  for j in jobs:
    if j.train is None:
      continue
    seeds = j.train.get("seeds", [j.train.get("seed", 0)])
    for s in seeds:
      baseline = j.baseline.replace("{seed}", str(s))
      assert baseline not in trained, f"{j.id} and {trained.get(baseline)} both write {baseline}"
      trained[baseline] = j.id
  for j in jobs:
    if j.pipeline is None or "--policy" not in j.pipeline:
      continue
    policy = j.pipeline[j.pipeline.index("--policy") + 1]
    if policy in trained:
      assert trained[policy] in j.after, (
        f"{j.id} corrects {policy} but does not wait for {trained[policy]}"
      )


def test_a_job_runs_with_its_xla_flags_added_to_xla_flags(tmp_path, monkeypatch):
  """ "xla_flags" reaches the job's process added to the XLA_FLAGS it was started with, and its
  attempt records them; a job without them sees XLA_FLAGS unchanged."""
  root = tmp_path / "repo"
  (root / "res").mkdir(parents=True)
  show = (
    "import os, sys; open(f'res/{sys.argv[1]}.txt', 'w').write(os.environ.get('XLA_FLAGS', ''))"
  )
  jobs = [
    {
      "id": "flagged",
      "command": ["python3", "-c", show, "flagged"],
      "xla_flags": "--xla_gpu_autotune_level=0",
      "min_s": 1,
    },
    {"id": "plain", "command": ["python3", "-c", show, "plain"], "min_s": 1},
  ]
  (root / "jobs.json").write_text(json.dumps(jobs))
  monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
  jobqueue.run("jobs.json", 100, tmp_path / "out", root=root)
  assert (root / "res/flagged.txt").read_text() == (
    "--xla_cpu_enable_fast_math=false --xla_gpu_autotune_level=0"
  )
  assert (root / "res/plain.txt").read_text() == "--xla_cpu_enable_fast_math=false"
  status = storage.read_json(root / "experiments/gpu/state/flagged/status.json")
  assert status["attempts"][0]["xla_flags"] == "--xla_gpu_autotune_level=0"
  assert (
    "xla_flags"
    not in storage.read_json(root / "experiments/gpu/state/plain/status.json")["attempts"][0]
  )
