"""The benchmark and experiment scripts the GPU calls run, exercised at toy sizes on causal_chain.

Device time is scarce (a broken script wastes a whole call), so each script the GPU plan depends on
runs here end to end in its own process, as the device host runs it, and its JSON is checked.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from c2net_jax import storage
from c2net_jax.evaluate import replication, stats

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess:
  env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
  proc = subprocess.run(
    [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
  )
  assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
  return proc


def test_rollout_modes_benchmark(tmp_path):
  out = tmp_path / "rollout_modes.json"
  _run(
    "benchmarks/rollout_modes.py",
    "--env",
    "causal_chain",
    "--envs",
    "4",
    "--steps",
    "5",
    "--repeats",
    "1",
    "--ncm-hidden",
    "8",
    "--state-refresh",
    "1",
    "5",
    "--state-vmap",
    "--out",
    str(out),
  )
  result = json.loads(out.read_text())
  assert result["env"] == "causal_chain" and result["device"]
  rows = result["rows"]
  assert [(r["num_envs"], r["mode"]) for r in rows] == [
    (4, m) for m in ("none", "precomputed", "state", "state/5", "state[vmap]")
  ]
  for r in rows:
    assert r["env_steps_per_s"] > 0 and r["compile_s"] > 0
    assert r["ratio_vs_none"] == pytest.approx(
      r["env_steps_per_s"]
      / next(x for x in rows if x["num_envs"] == r["num_envs"] and x["mode"] == "none")[
        "env_steps_per_s"
      ]
    )


def test_train_throughput_benchmark_times_seeds_side_by_side(tmp_path):
  out = tmp_path / "train_throughput.json"
  _run(
    "benchmarks/train_throughput.py",
    *("--envs", "causal_chain", "--algos", "ppo", "--preset", "smoke"),
    *("--epoch-steps", "4096", "--epochs", "1", "--seeds", "1", "2", "--out", str(out)),
    *("--set", "num_envs=32"),
  )
  rows = json.loads(out.read_text())["rows"]
  assert [(r["env"], r["algo"], r["seeds"]) for r in rows] == [
    ("causal_chain", "ppo", s) for s in (1, 2)
  ]
  assert all(r["num_envs"] == 32 and r["overrides"] == {"num_envs": 32} for r in rows)
  assert rows[1]["env_steps_per_epoch"] == 2 * rows[0]["env_steps_per_epoch"]  # every seed's steps
  assert all(r["env_steps_per_s"] > 0 and r["compile_s"] > 0 for r in rows)


def test_stack_memory_benchmark_measures_both_ways(tmp_path):
  """benchmarks/stack_memory.py: one row per way of stacking, each from its own process, sized by the
  seed state it built."""
  out = tmp_path / "stack_memory.json"
  _run(
    "benchmarks/stack_memory.py",
    *("--env", "causal_chain", "--preset", "smoke", "--seeds", "2", "--out", str(out)),
  )
  rows = json.loads(out.read_text())["rows"]
  assert [r["way"] for r in rows] == ["all_at_once", "stack_seeds"]
  for r in rows:
    assert r["seed_state_gb"] > 0 and r["stack_gb"] == 2 * r["seed_state_gb"]
    assert r["peak_above_one_seed_gb"] >= 0


def test_ncm_speed_benchmark(tmp_path):
  aggregation = "auto"  # as the GPU calls run it (dense there, segment on a CPU)
  _run(
    "benchmarks/ncm_speed.py",
    "--hidden",
    "8",
    "--epochs",
    "1",
    "--repeats",
    "1",
    "--states",
    "16",
    "--seeds",
    "1,2",
    "--aggregation",
    aggregation,
    "--out",
    str(tmp_path),
  )
  (path,) = tmp_path.glob("ncm_speed_*.json")
  result = json.loads(path.read_text())
  assert result["aggregation"] == aggregation
  assert set(result["training"]) == {"1", "2"}
  ratio = result["training"]["2"]["train_s"] / result["training"]["1"]["train_s"]
  assert result["ratio_train_s"] == pytest.approx(ratio)
  assert result["target_met"] == (ratio <= 2.0)
  assert (
    result["state_weights"]["states"] == 16 and result["state_weight_vector"]["us_per_state"] > 0
  )


def test_state_weight_cost_benchmark(tmp_path):
  out = tmp_path / "state_weight_cost.json"
  _run(
    "benchmarks/state_weight_cost.py",
    "--hidden",
    "4",
    "--seeds",
    "1",
    "2",
    "--states",
    "4",
    "--repeats",
    "1",
    "--out",
    str(out),
  )
  result = json.loads(out.read_text())
  assert result["edges"] == 4344 and result["n_state"] == 244
  rows = result["rows"]
  assert [(r["seeds"], r["path"]) for r in rows] == [
    (s, p) for s in (1, 2) for p in ("joint", "split", "batched")
  ]
  for row in rows:
    if row["path"] != "joint":
      assert row["max_rel_diff_vs_joint"] < 1e-4  # the same weights every way
      assert row["flop_ratio_vs_joint"] < 1.0


def test_background_jobs_outlive_their_call_and_export(tmp_path):
  """experiments/gpu/bg.sh: a started job keeps running after `start` returns, `wait` sees it end with
  its exit code, and `export` brings its log and result archive back as at most a few files."""
  bg = ["bash", str(ROOT / "experiments" / "gpu" / "bg.sh")]
  name = f"pytest-{os.getpid()}"
  job = (
    f"sleep 1; mkdir -p runs/bg/{name}-out && echo result > runs/bg/{name}-out/r.txt && "
    f"tar czf runs/bg/{name}-out/r.tgz -C runs/bg/{name}-out r.txt; echo finished; exit 3"
  )
  try:
    started = subprocess.run(
      [*bg, "start", name, "bash", "-c", job], cwd=ROOT, capture_output=True, text=True, timeout=30
    )
    assert started.returncode == 0 and "started" in started.stdout
    assert not (
      ROOT / "runs" / "bg" / f"{name}.rc"
    ).exists()  # still running once `start` has returned
    subprocess.run([*bg, "wait", "30", name], cwd=ROOT, check=True, capture_output=True, timeout=60)
    assert (ROOT / "runs" / "bg" / f"{name}.rc").read_text().strip() == "3"
    shown = subprocess.run(
      [*bg, "show", name], cwd=ROOT, capture_output=True, text=True, timeout=30
    ).stdout
    assert "ended, rc 3" in shown and "finished" in shown
    subprocess.run(
      [*bg, "export", str(tmp_path / "out")], cwd=ROOT, check=True, capture_output=True, timeout=60
    )
    exported = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert "logs.tgz" in exported and "bundle-0.tar" in exported and len(exported) <= 8
    import tarfile

    with tarfile.open(tmp_path / "out" / "bundle-0.tar") as t:
      assert f"{name}-out-r.tgz" in t.getnames()
  finally:
    for p in (ROOT / "runs" / "bg").glob(f"{name}*"):
      shutil.rmtree(p) if p.is_dir() else p.unlink()


def _merge_rows(results: str, label: str, env: str, algos: list[str], barrier) -> None:
  sys.path.insert(0, str(ROOT / "experiments"))
  import smoke_matrix

  barrier.wait(60)  # both writers start together
  for algo in algos:
    smoke_matrix.merge_row(Path(results) / label, _fake_row(env, algo), label)


def _fake_row(env: str, algo: str) -> dict:
  return {
    "env": env,
    "algo": algo,
    "device": "cpu",
    "baseline_final_eval_return": 1.0,
    "graph_edges": 3,
    "chosen": {"lam": 0.5, "tau": 1.0, "correction_helps_on_validation": True},
    "reported_arm": {"lam": 0.5, "tau": 1.0, "is_chosen": True},
    "n_episodes": 4,
    "baseline_mean": 1.0,
    "treated_mean": 2.0,
    "pct_change": 100.0,
    "diff_ci": [0.5, 1.5],
    "paired_p": 0.01,
    "welch_p": 0.02,
    "cohens_d": 1.0,
    "fall_rate": {"baseline": 1.0, "treated": 0.5},
    "state_prediction": None,
    "overrides": {},
  }


def test_smoke_matrix_subsets_share_one_table(tmp_path):
  """Two matrices of other (env, algo) subsets writing one label at the same time keep every row
  (the table is re-read under a lock at each write), and a rerun row replaces its own."""
  import multiprocessing

  ctx = multiprocessing.get_context("spawn")
  algos = [f"a{i}" for i in range(40)]
  barrier = ctx.Barrier(2)
  procs = [
    ctx.Process(target=_merge_rows, args=(str(tmp_path), "lbl", env, algos, barrier))
    for env in ("hopper", "humanoid")
  ]
  for p in procs:
    p.start()
  for p in procs:
    p.join(120)
    assert p.exitcode == 0
  rows = json.loads((tmp_path / "lbl" / "table.json").read_text())
  assert sorted((r["env"], r["algo"]) for r in rows) == sorted(
    (e, a) for e in ("hopper", "humanoid") for a in algos
  )
  assert [r["env"] for r in rows] == ["hopper"] * 40 + ["humanoid"] * 40  # the table's env order
  md = (tmp_path / "lbl" / "table.md").read_text()
  assert md.count("| hopper |") == 40 and md.count("| humanoid |") == 40
  sys.path.insert(0, str(ROOT / "experiments"))
  import smoke_matrix

  smoke_matrix.merge_row(tmp_path / "lbl", {**_fake_row("hopper", "a3"), "pct_change": -7.0}, "lbl")
  rows = json.loads((tmp_path / "lbl" / "table.json").read_text())
  assert len(rows) == 80 and [
    r["pct_change"] for r in rows if r["algo"] == "a3" and r["env"] == "hopper"
  ] == [-7.0]


def _seed(seed: int, change: float, versus: dict[str, float], chosen: bool = True) -> dict:
  return {
    "seed": seed,
    "chosen_change": change if chosen else 0.0,
    "chosen_pct": change / 10 if chosen else 0.0,
    "chosen_on_validation": chosen,
    "helped": chosen and change > 0,
    "causal_minus_control": versus,
  }


def test_seed_replication_verdict_needs_every_control_beaten_across_seeds():
  """Attributable only when the change's CI over seeds and causal minus every control's CI over
  seeds are above zero; a control that matches the causal arm on one seed in three is enough to
  leave a CI spanning zero, and lambda = 0 seeds count as no change."""
  sys.path.insert(0, str(ROOT / "experiments"))

  beaten = [
    _seed(s, 10.0 + s, {"negated": 5.0 + s, "permuted-10": 3.0 + 0.5 * s}) for s in range(3)
  ]
  s = replication.summarize(beaten)
  assert s["sentence"].startswith("Attributable to the causal weights")
  assert s["change"]["mean"] == 11.0 and s["change"]["ci"][0] > 0
  assert "strongest: permuted-10" in s["sentence"]
  matched = beaten[:2] + [_seed(2, 12.0, {"negated": -9.0, "permuted-10": 4.0})]
  s = replication.summarize(matched)
  assert s["sentence"].startswith("Not attributable") and "1 of 2 controls" in s["sentence"]
  none = [_seed(i, 5.0, {"negated": 1.0}, chosen=i == 0) for i in range(3)]
  s = replication.summarize(none)
  assert s["change"]["mean"] == 5.0 / 3 and s["fraction_chosen"] == 1 / 3
  assert "is not above zero" in s["sentence"]
  assert replication.summarize(beaten[:1])["sentence"].startswith("One seed only")
  # Sampled permutations differ between seeds: they line up by their order, the rest by name.
  sampled = [_seed(s, 10.0, {f"permuted-{s}{s + 1}": 1.0 + s, "negated": 2.0}) for s in range(2)]
  assert replication.summarize(sampled)["causal_minus_control"]["permuted-sample-0"]["mean"] == 1.5


def test_seed_replication_keeps_recorded_seeds_whose_runs_are_gone(tmp_path):
  """A tabulation over seeds whose run directories are gone keeps their recorded rows (so seeds run
  on different days add up), never rows made with another policy, and refuses (exit 2) a table made
  with other settings; a discovery variant is a row of its own, named and labelled by it."""
  sys.path.insert(0, str(ROOT / "experiments"))
  import seed_replication

  rows = [
    {
      **_seed(s, 10.0 + s, {"negated": 5.0 + s}),
      "device": "cpu",
      "baseline_return": 100.0,
      "chosen": [0.5, 1.0],
      "reported_arm": [0.5, 1.0],
      "reported_change": 10.0 + s,
      "reported_ci": [9.0, 11.0 + s],
      "episodes": 16,
    }
    for s in range(2)
  ]
  settings = {"preset": "smoke", "eval_envs": 16}
  policies = {0: "dir0", 1: "dir1"}
  dest = tmp_path / "results" / "hopper-ppo-smoke"
  seed_replication.write_table(
    dest, "hopper", "ppo", "smoke", {r["seed"]: r for r in rows}, settings, policies, []
  )
  path = dest / "seeds.json"
  assert seed_replication.recorded_rows(path, settings, policies) == ({0: rows[0], 1: rows[1]}, {})
  with pytest.raises(ValueError, match="other settings"):  # it would be overwritten
    seed_replication.recorded_rows(path, {**settings, "eval_envs": 128}, policies)
  assert seed_replication.recorded_rows(path, settings, {0: "dir0", 1: "other"}) == (
    {0: rows[0]},
    {},
  )
  assert seed_replication.recorded_rows(path, settings, None) == ({}, {})
  # The script, with no run directories at all, re-tabulates from the recorded rows.
  _run(
    "experiments/seed_replication.py",
    "--envs",
    "hopper",
    "--algos",
    "ppo",
    "--preset",
    "smoke",
    "--seeds",
    "0",
    "1",
    "--policy",
    "dir0",
    "dir1",
    "--eval-envs",
    "16",
    "--tabulate-only",
    "--runs",
    str(tmp_path / "no-runs"),
    "--results",
    str(tmp_path / "results"),
  )
  again = json.loads(path.read_text())
  assert again["rows"] == rows
  assert again["summary"] == replication.summarize(rows, paper_pct=14.6)  # hopper PPO's
  # The recorded command names the results folder it was written to (not the default one).
  assert again["command"].endswith(
    f"--seeds 0 1 --policy dir0 dir1 --eval-envs 16 --results {tmp_path / 'results'}"
  )
  args = ["experiments/seed_replication.py", "--envs", "hopper", "--algos", "ppo", "--seeds", "0"]
  args += ["--tabulate-only", "--results", str(tmp_path / "results")]
  refused = subprocess.run(
    [sys.executable, *args, "--eval-envs", "64"], cwd=ROOT, capture_output=True, text=True
  )
  assert refused.returncode == 2 and "other settings" in refused.stderr
  assert "Traceback" not in refused.stderr and json.loads(path.read_text()) == again
  # An --action-squares row lives beside the plain one, its settings and label saying so.
  squares = tmp_path / "results" / "hopper-ppo-smoke-squares"
  variant = {**settings, "action_squares": True}
  moved = {**rows[0], "train_device": "gpu0"}  # trained on one device, corrected on another
  seed_replication.write_table(squares, "hopper", "ppo", "smoke", {0: moved}, variant, policies, [])
  assert seed_replication.recorded_rows(squares / "seeds.json", variant, policies)[0] == {0: moved}
  assert (squares / "README.md").read_text().startswith("# hopper/ppo (smoke (--action-squares))")
  assert "| 0 | cpu (trained on gpu0) |" in (squares / "README.md").read_text()
  assert "| negated | +5.00 [n/a] |" in (squares / "README.md").read_text()  # one seed: no CI
  assert "over the 1 seed that reached the sweep" in (squares / "README.md").read_text()
  index = (tmp_path / "results" / "README.md").read_text()
  assert (
    "| hopper | ppo | smoke |" in index and "| hopper | ppo | smoke (--action-squares) |" in index
  )
  assert "| 0 | cpu | 100.0 | (0.5, 1) |" in (dest / "README.md").read_text()
  # The index of every tabulated row beside it.
  index = (tmp_path / "results" / "README.md").read_text()
  assert "| hopper | ppo | smoke | 2 | 16 | +10.50 [" in index
  assert "(hopper-ppo-smoke/README.md)" in index


def test_seed_replication_lists_stopped_seeds_among_those_tried(tmp_path):
  """A seed whose pipeline exits with an error is recorded with that error, kept on re-tabulation,
  and counted in the fractions of seeds chosen and helped (not in the change)."""
  sys.path.insert(0, str(ROOT / "experiments"))
  import seed_replication

  rc, error = seed_replication.run_pipeline(
    [sys.executable, "-c", "import sys; sys.exit('c2net: error: no path from any action (here)')"]
  )
  assert (rc, error) == (1, "no path from any action (here)")
  stop = seed_replication.stopped_row(2, rc, error)
  rows = [_seed(s, 10.0 + s, {"negated": 5.0 + s}) for s in range(2)]
  s = replication.summarize(rows, [stop])
  assert s["stopped"] == [2] and s["fraction_chosen"] == 2 / 3 and s["change"]["mean"] == 10.5
  assert s["sentence"].endswith(
    "1 of 3 seeds stopped before the sweep (seed 2: no path from any action)."
  )
  rows = [
    {**r, "device": "cpu", "baseline_return": 1.0, "chosen": [0.5, 1.0], "reported_arm": [0.5, 1.0]}
    | {"reported_change": 1.0, "reported_ci": [0.0, 2.0], "episodes": 16}
    for r in rows
  ]
  dest = tmp_path / "hopper-ppo-smoke"
  settings = {"preset": "smoke", "eval_envs": None}
  seed_replication.write_table(
    dest, "hopper", "ppo", "smoke", dict(enumerate(rows)), settings, None, [], {2: stop}
  )
  assert seed_replication.recorded_rows(dest / "seeds.json", settings, None) == (
    dict(enumerate(rows)),
    {2: stop},
  )
  text = (dest / "README.md").read_text()
  assert "3 training seeds" in text and "--seeds 0 1 2" in text
  assert "Seed 2 stopped before the sweep (exit code 1): no path from any action (here)" in text
  assert "| hopper | ppo | smoke | 2 (+1 stopped) |" in (tmp_path / "README.md").read_text()


def test_slim_wheels_drops_mjx_test_models_and_keeps_record_consistent(tmp_path):
  """experiments/gpu/slim_wheels.py: the test models leave the wheel and its RECORD, everything else
  stays byte-identical, a second run changes nothing, and other wheels are not touched."""
  import zipfile

  files = {
    "mujoco/mjx/__init__.py": b"x = 1\n",
    "mujoco/mjx/test_data/humanoid.xml": b"<mujoco/>" * 100,
    "mujoco_mjx-9.9.dist-info/METADATA": b"Name: mujoco-mjx\n",
  }
  record = "".join(f"{name},sha256=abc,{len(data)}\n" for name, data in files.items())
  wheel = tmp_path / "mujoco_mjx-9.9-py3-none-any.whl"
  with zipfile.ZipFile(wheel, "w") as z:
    for name, data in files.items():
      z.writestr(name, data)
    z.writestr("mujoco_mjx-9.9.dist-info/RECORD", record + "mujoco_mjx-9.9.dist-info/RECORD,,\n")
  other = tmp_path / "brax-1.0-py3-none-any.whl"
  with zipfile.ZipFile(other, "w") as z:
    z.writestr("brax/test_data/a.xml", b"keep")
  other_bytes = other.read_bytes()

  out = _run("experiments/gpu/slim_wheels.py", str(tmp_path)).stdout
  assert "mujoco_mjx-9.9-py3-none-any.whl: -" in out
  with zipfile.ZipFile(wheel) as z:
    names = set(z.namelist())
    assert "mujoco/mjx/test_data/humanoid.xml" not in names
    assert z.read("mujoco/mjx/__init__.py") == files["mujoco/mjx/__init__.py"]
    listed = {ln.split(",")[0] for ln in z.read("mujoco_mjx-9.9.dist-info/RECORD").decode().split()}
  assert listed == names
  assert other.read_bytes() == other_bytes
  before = wheel.read_bytes()
  assert "unchanged" in _run("experiments/gpu/slim_wheels.py", str(tmp_path)).stdout
  assert wheel.read_bytes() == before


def test_slim_wheels_no_rendering_deletes_only_the_opengl_wheels(tmp_path):
  """--no-rendering removes pyopengl and glfw wheels and leaves the others; without it they stay."""
  names = (
    "pyopengl-4.0-py3-none-any.whl",
    "glfw-2.1-py3-none-any.whl",
    "brax-1.0-py3-none-any.whl",
  )
  for name in names:
    (tmp_path / name).write_bytes(b"PK")
  _run("experiments/gpu/slim_wheels.py", str(tmp_path))
  assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)
  out = _run("experiments/gpu/slim_wheels.py", str(tmp_path), "--no-rendering").stdout
  assert "pyopengl-4.0-py3-none-any.whl: deleted" in out
  assert [p.name for p in tmp_path.iterdir()] == ["brax-1.0-py3-none-any.whl"]


def test_train_paper_packs_a_finished_run_and_takes_it_back_from_carry(tmp_path):
  """experiments/gpu/train_paper.sh: a finished run is packed with only its snapshot and final
  checkpoints, params only (no loop state), and its table row written; a later job that finds the
  archive in CARRY unpacks it and does not train again."""
  import tarfile

  def train_paper(runs: Path, carry: Path, out: Path) -> str:
    env = dict(
      os.environ,
      PRESET="smoke",
      NUM_EVALS="5",
      OVERRIDES="num_timesteps=20480",
      OUT=str(out),
      RUNS=str(runs),
      CARRY=str(carry),
      PYTHONPATH=str(ROOT),
    )
    proc = subprocess.run(
      ["bash", str(ROOT / "experiments" / "gpu" / "train_paper.sh"), "300", "causal_chain/ppo"],
      cwd=ROOT,
      env=env,
      capture_output=True,
      text=True,
      timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc.stdout

  name = "train-causal_chain-ppo-smoke"
  train_paper(tmp_path / "runs", tmp_path / "none", tmp_path / "out")
  info = json.loads((tmp_path / "runs" / name / "run.json").read_text())
  with tarfile.open(tmp_path / "out" / f"{name}.tgz") as t:
    names = t.getnames()
  steps = {int(n.split("/")[2]) for n in names if n.count("/") >= 2 and "/checkpoints/0" in n}
  assert steps == {int(s) for s in info["snapshots"].values()} | {int(info["final_step"])}
  assert set(info["checkpoint_steps"]) - steps  # some checkpoint was saved and left out
  assert not [n for n in names if n.endswith("loop_state.npz")]
  assert (
    "| causal_chain | ppo | smoke |" in (tmp_path / "out" / "train" / "train_table.md").read_text()
  )

  again = train_paper(tmp_path / "runs2", tmp_path / "out", tmp_path / "out2")
  assert f"{name}: resumed from" in again and f"{name}: already finished" in again
  assert json.loads((tmp_path / "runs2" / name / "run.json").read_text()) == info


def test_seed_rows_leave_out_inert_controls_and_flag_collapsed_policies(tmp_path):
  """A seed row screens its sweep (`controls.screen`): the committed humanoid PPO sb3 sweep's
  random-graph control has all-zero weights, so it is left out, named, and not the strongest; the
  row records which controls chose a setting and the reported arm's validation figures. Across
  seeds a control is compared over the seeds where it ran, and a seed far below the others is
  flagged as a collapsed policy. `--sweep SEED=PATH` rebuilds a gone seed's row from such a file."""
  sys.path.insert(0, str(ROOT / "experiments"))
  from c2net_jax.evaluate import controls

  path = "experiments/results/paper/humanoid-ppo-sb3/controls/sweep.json"
  sweep = json.loads((ROOT / path).read_text())
  row = replication.seed_row(0, sweep, "cpu")
  assert row["excluded_controls"] == {"random-graph": controls.ZERO_WEIGHTS}
  assert (
    "random-graph" not in row["causal_minus_control"] and len(row["causal_minus_control"]) == 12
  )
  assert (
    row["controls_chosen"] == {}
    and "Excluded as no placebo: random-graph" in (row["within_seed_verdict"])
  )
  assert "stage_s" not in row  # none given (a row rebuilt from a sweep.json alone)
  # Stage seconds come from summary.json; a sweep that reused a killed process's arm groups says so.
  resumed = {**sweep, "timing": {**sweep["timing"], "validation": {"arms_reused": 85}}}
  timed = replication.seed_row(
    0, resumed, "cpu", stage_s={"collect": 93.1, "fit": 477.8, "sweep": 1085.4}
  )
  assert timed["stage_s"]["fit"] == 477.8 and timed["sweep_resumed"]
  assert not replication.seed_row(0, sweep, "cpu", stage_s={"fit": 1.0})["sweep_resumed"]
  import seed_replication

  text = seed_replication.markdown(
    "humanoid", "ppo", "sb3", [timed], replication.summarize([timed]), "c"
  )
  assert "| - / 93 / 478 / 1085 (sweep resumed) |" in text
  arm = next(g for g in sweep["grid"][1:] if [g["lam"], g["tau"]] == row["reported_arm"])
  assert row["reported_validation"] == {
    "pct_change": arm["val_pct_change"],
    "paired_p": arm["val_paired_p"],
  }
  rows = [
    {**_seed(s, 1.0, {"negated": 1.0 + s, "random-graph": 2.0 + s}), "baseline_return": b}
    for s, b in enumerate((1000.0, 900.0, 200.0))
  ]
  del rows[0]["causal_minus_control"]["random-graph"]  # left out on seed 0
  s = replication.summarize(rows)
  assert s["causal_minus_control"]["random-graph"]["n"] == 2
  assert s["causal_minus_control"]["negated"]["n"] == 3 and s["collapsed"] == [2]
  assert "Seed 2 is a collapsed policy (uncorrected return 200.0" in s["sentence"]
  # The table rebuilt from the kept sweep.json, its command naming the file.
  settings = {"preset": "sb3", "eval_envs": 16}
  results = tmp_path / "results"
  _run(
    "experiments/seed_replication.py",
    *("--envs", "humanoid", "--algos", "ppo", "--preset", "sb3", "--seeds", "0"),
    *("--eval-envs", "16", "--tabulate-only", "--runs", str(tmp_path / "no-runs")),
    *("--results", str(results), "--sweep", f"0={path}"),
  )
  table = json.loads((results / "humanoid-ppo-sb3" / "seeds.json").read_text())
  assert table["settings"] == settings and table["command"].endswith(f"--sweep 0={path}")
  assert table["rows"][0]["excluded_controls"] == row["excluded_controls"]
  assert table["rows"][0]["device"] == "not recorded"  # no recorded row to take it from
  text = (results / "humanoid-ppo-sb3" / "README.md").read_text()
  assert "- Seed 0: left out as no placebo: random-graph (its weights are all zero" in text


def test_paper_table_words_say_what_happened():
  """Where lambda = 0 was chosen nothing is deployed: the verdict says so, with the best validation
  arm's held-out change, never "reversed"; a bar the baseline's CI holds is "mean meets, CI spans"."""
  sys.path.insert(0, str(ROOT / "experiments"))
  import paper_table

  def summary(helps: bool, pct: float, ci: tuple[float, float]) -> dict:
    return {
      "chosen": {"correction_helps_on_validation": helps},
      "heldout": {"return": {"pct_change": pct, "diff_ci": ci}},
    }

  lost = summary(False, -53.9, (-2223.5, -1472.2))
  assert replication.verdict(lost, 18.5) == "not deployed"
  assert replication.verdict_words(lost, 18.5) == (
    "no setting chosen (lambda = 0); best validation arm -53.9 % held out"
  )
  assert replication.verdict_words(summary(True, 7.0, (193.2, 201.4)), 14.6) == "direction only"
  assert replication.verdict_words(summary(True, -3.0, (-9.0, -1.0)), 14.6).startswith("reversed")
  assert replication.verdict_words(summary(True, 1.0, (-1.0, 3.0)), 14.6).startswith(
    "not confirmed"
  )
  assert paper_table.bar_label(3187.7, [2690.6, 3684.8], 3000.0) == "mean meets, CI spans"
  assert paper_table.bar_label(2900.0, [2690.6, 3100.0], 3000.0) == "mean below, CI spans"
  assert paper_table.bar_label(2812.9, [2809.1, 2816.6], 2500.0) == "meets"
  assert paper_table.bar_label(1300.0, [1198.0, 1402.0], 4500.0) == "below"


def test_train_table_says_where_the_ci_spans_the_reference():
  """ "within 15 %" is said of the final mean's 95 % CI: hopper PPO sb3's 2096.3 (Brax's std over 16
  eval episodes) is short of 0.85 x 2500 on its mean, and its CI holds that target."""
  sys.path.insert(0, str(ROOT / "experiments"))
  import train_table

  ci = stats.t_interval(2200.0, 300.0, 16)
  assert ci[0] < 2200.0 < ci[1]
  assert train_table.within_label(2200.0, ci, 2125.0) == "mean within, CI spans"
  assert train_table.within_label(2500.0, [2400.0, 2600.0], 2125.0) == "yes"
  assert train_table.within_label(1000.0, [900.0, 1100.0], 2125.0) == "**no**"
  r = train_table.row(ROOT / "experiments" / "results" / "baselines" / "hopper-ppo-sb3")
  assert r["within_15pct"] is False and r["within_15pct_label"] == "mean short, CI spans"


def test_minimum_detectable_effect_has_its_power():
  """seed_replication's minimum detectable effect: a t-test over that many seeds with that spread
  detects it with about 80 % power by the exact noncentral-t power (the t + t approximation is
  below it by less than 0.035 from three seeds on); none without spread; the paper's figure placed
  against the CI."""
  import numpy as np
  from scipy import stats

  sys.path.insert(0, str(ROOT / "experiments"))

  for n in (3, 5, 10, 30):
    x = np.random.default_rng(n).normal(5.0, 2.0, n)
    mde, se, df = replication.detectable(list(x)), x.std(ddof=1) / np.sqrt(n), n - 1
    tc = stats.t.ppf(0.975, df)
    power = 1 - stats.nct.cdf(tc, df, mde / se) + stats.nct.cdf(-tc, df, mde / se)
    assert 0.765 < power <= 0.801, (n, power)
  assert replication.detectable([0.0, 0.0, 0.0]) is None and replication.detectable([1.0]) is None
  assert [replication.paper_place(p, [-6.4, 28.0]) for p in (14.6, 30.0, -10.0)] == [
    "inside",
    "above",
    "below",
  ]
  assert replication.paper_place(None, [0.0, 1.0]) is None


@pytest.mark.parametrize(
  "script, args, message",
  [
    ("weighting_sweeps.py", ["no/such/run"], "no/such/run is not a finished pipeline run"),
    ("weighting_sweeps.py", ["r", "--weightings", "gian"], "unknown weighting 'gian'"),
    ("weighting_sweeps.py", ["r", "--controls", "--envs", "1"], "--envs must be at least 2"),
    ("snapshot_sweeps.py", ["no/such/run"], "no/such/run is not a finished pipeline run"),
    ("smoke_matrix.py", ["--set", "ncm.hidden"], "--set expects KEY=VALUE"),
    ("seed_replication.py", ["--jobs", "0"], "--jobs must be at least 1"),
    ("seed_replication.py", ["--arm-chunk", "0"], "--arm-chunk must be at least 1"),
    ("../benchmarks/seed_jobs.py", ["--jobs", "0"], "--jobs values must be at least 1"),
    ("../benchmarks/fit_compile.py", ["--epochs", "0"], "--epochs must be at least 1"),
    ("../benchmarks/fit_compile.py", ["--variant", "noname"], "--variant takes NAME=FLAGS"),
  ],
)
def test_scripts_refuse_bad_input_in_one_line(script, args, message):
  """Exit code 2 and one `<script>: error:` line, before any JAX work."""
  env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
  proc = subprocess.run(
    [sys.executable, f"experiments/{script}", *args],
    cwd=ROOT,
    env=env,
    capture_output=True,
    text=True,
    timeout=120,
  )
  assert proc.returncode == 2, proc.stderr
  (line,) = proc.stderr.splitlines()
  assert line.startswith(f"{Path(script).name}: error: ") and message in line


def test_lunar_lander_collects_with_the_library_collect_config(monkeypatch):
  """LunarLander transitions (Table 1's env) from `CollectConfig`: its size, seed and noise, and its
  `episode_length` as Gymnasium's time limit."""
  import numpy as np

  from c2net_jax.collect import CollectConfig

  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  from lunar_lander import collect_lunar_lander

  config = CollectConfig(num_transitions=300, noise_std=0.3, episode_length=50, seed=1)
  data = collect_lunar_lander(config)
  assert data.obs.shape == (300, 8) and data.action.shape == (300, 2)
  assert np.bincount(data.episode_id).max() <= 50
  assert data.meta["collect"]["episode_length"] == 50 and data.meta["episodes"] >= 6
  again = collect_lunar_lander(config)
  np.testing.assert_array_equal(again.action, data.action)  # the same seed, the same episodes


def test_seed_replication_tabulates_a_landed_stopped_run_as_stopped(tmp_path, monkeypatch):
  """`--tabulate-only` over run directories landed from elsewhere: a seed whose run holds the
  pipeline's `stopped.json` is listed as stopped with its reason, among the seeds tried."""
  sys.path.insert(0, str(ROOT / "experiments"))
  import seed_replication

  frozen = ROOT / "tests/data/hopper-ppo-sb3"
  runs, results = tmp_path / "runs", tmp_path / "results"
  for seed in (0, 1):
    (runs / f"hopper-ppo-smoke-s{seed}/stages/sweep-0").mkdir(parents=True)
    shutil.copy(frozen / "controls/sweep.json", runs / f"hopper-ppo-smoke-s{seed}/stages/sweep-0")
    shutil.copy(frozen / "summary.json", runs / f"hopper-ppo-smoke-s{seed}/summary.json")
  stopped = {"stage": "fit", "error": "the causal graph has no path from any action (here)"}
  storage.write_json(runs / "hopper-ppo-smoke-s2/stopped.json", stopped)
  monkeypatch.setattr(seed_replication, "run_pipeline", lambda *a: pytest.fail("nothing to run"))
  argv = ["seed_replication.py", "--seeds", "0", "1", "2", "--tabulate-only"]
  monkeypatch.setattr(sys, "argv", [*argv, "--runs", str(runs), "--results", str(results)])
  seed_replication.main()
  table = storage.read_json(results / "hopper-ppo-smoke/seeds.json")
  assert [r["seed"] for r in table["rows"]] == [0, 1]
  assert table["summary"]["stopped"] == [2]
  text = (results / "hopper-ppo-smoke/README.md").read_text()
  assert "Seed 2 stopped before the sweep (exit code 2): the causal graph has no path" in text
  # Without --tabulate-only the stopped seed is not run again either.
  monkeypatch.setattr(sys, "argv", [*argv[:-1], "--runs", str(runs), "--results", str(results)])
  seed_replication.main()
  assert storage.read_json(results / "hopper-ppo-smoke/seeds.json")["summary"]["stopped"] == [2]


def test_seed_replication_runs_seeds_side_by_side_with_jobs(tmp_path, monkeypatch, capsys):
  """`--jobs 2` runs two seeds' pipelines at once and tabulates each as it finishes: both seeds of
  a stand-in pipeline (it writes a committed run's summary and controls sweep) overlap in time, and
  the table holds both rows, as with one job."""
  import threading

  sys.path.insert(0, str(ROOT / "experiments"))
  import seed_replication

  frozen = ROOT / "tests/data/hopper-ppo-sb3"
  spans, lock, cmds = {}, threading.Lock(), []

  def pipeline(cmd, prefix=""):
    t0 = time.perf_counter()
    out = Path(cmd[cmd.index("--out") + 1])
    (out / "stages/sweep-0").mkdir(parents=True)
    shutil.copy(frozen / "controls/sweep.json", out / "stages/sweep-0/sweep.json")
    time.sleep(1.0)
    shutil.copy(frozen / "summary.json", out / "summary.json")
    with lock:
      spans[int(cmd[cmd.index("--seed") + 1])] = (t0, time.perf_counter(), prefix)
      cmds.append(cmd)
    return 0, None

  monkeypatch.setattr(seed_replication, "run_pipeline", pipeline)
  tables = {}
  for jobs in (1, 2):
    results = tmp_path / f"results-{jobs}"
    argv = ["seed_replication.py", "--seeds", "0", "1", "--jobs", str(jobs)]
    argv += ["--runs", str(tmp_path / f"runs-{jobs}"), "--results", str(results)]
    argv += ["--arm-chunk", "8"] if jobs == 2 else []  # resumable sweeps: not a setting of the row
    monkeypatch.setattr(sys, "argv", argv)
    spans.clear()
    cmds.clear()
    seed_replication.main()
    assert all(("--arm-chunk" in c) == (jobs == 2) for c in cmds) and len(cmds) == 2
    assert jobs == 1 or all(c[c.index("--arm-chunk") + 1] == "8" for c in cmds)
    (a0, a1, prefix), (b0, b1, _) = spans[0], spans[1]
    assert (max(a0, b0) < min(a1, b1)) == (jobs == 2)  # overlapping only with two jobs
    assert prefix == ("[seed 0] " if jobs == 2 else "")
    table = storage.read_json(results / "hopper-ppo-smoke/seeds.json")
    assert [r["seed"] for r in table["rows"]] == [0, 1]
    tables[jobs] = table["rows"]
    assert "--arm-chunk" not in table["command"]
  assert tables[1] == tables[2]
  assert "hopper/ppo seed 1: rc 0" in capsys.readouterr().out


def _discovered_run(path: Path, data, settings: dict) -> Path:
  """A finished pipeline run as far as discovery: its transitions, its graph and its summary."""
  from c2net_jax.discover import DiscoverConfig, discover_graph

  data.save(path / "stages" / "collect-c" / "transitions.npz")
  discover_graph(data, DiscoverConfig(**settings)).save(
    path / "stages" / "discover-d" / "graph.json"
  )
  config = {"env": "causal_chain", "algo": "ppo", "preset": "smoke", "seed": 0}
  config |= {"discover": settings, "ncm": {"horizon": 1}}
  summary = {"config": config, "stage_keys": {"collect": "c", "discover": "d"}}
  (path / "summary.json").write_text(json.dumps(summary))
  return path


def test_action_squares_rediscovers_a_run_with_and_without_squares(tmp_path, chain_data, capsys):
  """experiments/action_squares.py reads a run's transitions and discover settings: its plain row is
  the run's own graph, and on the linear causal_chain (no quadratic term) both variants find the
  true action -> reward edges and a path. A run discovered another way is refused in one line."""
  import dataclasses

  sys.path.insert(0, str(ROOT / "experiments"))
  import action_squares

  from c2net_jax.discover import DiscoverConfig
  from c2net_jax.graph import CausalGraph
  from c2net_jax.run_dir import RunDir

  settings = dataclasses.asdict(DiscoverConfig())
  run = _discovered_run(tmp_path / "run", chain_data, settings)
  out = tmp_path / "out"
  action_squares.main([str(run), "--out", str(out)])
  (row,) = json.loads((out / "action_squares.json").read_text())["rows"]
  assert row["plain"] == action_squares.graph_figures(CausalGraph.load(RunDir(run).graph()), 1)
  import envs

  n = chain_data.spec.obs_size
  truth = envs.make("causal_chain").true_adjacency()[n:, n:]  # actions -> rewards
  names = chain_data.spec.action_names
  for variant in ("plain", "squares"):
    found = row[variant]["action_reward_edges"]
    for k, reward in enumerate(chain_data.spec.reward_names):
      assert found[reward] == sorted(n for n, t in zip(names, truth[:, k]) if t), (variant, reward)
    assert row[variant]["path"]
  assert "| run | 0 | squares |" in (out / "README.md").read_text()

  rff = _discovered_run(tmp_path / "rff", chain_data, {**settings, "test": "rff"})
  with pytest.raises(SystemExit) as e:
    action_squares.main([str(rff), "--out", str(tmp_path / "out2")])
  assert e.value.code == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith("action_squares.py: error:") and "\n" not in err


def test_land_sh_without_the_project_environment_is_one_line_and_changes_nothing(tmp_path):
  """experiments/gpu/land.sh under a python3 that cannot import the package stops with exit code 2
  and one line on stderr, before it touches the checkout (no sparse-checkout change, no landing)."""
  fake = tmp_path / "bin" / "python3"
  fake.parent.mkdir()
  fake.write_text("#!/bin/sh\nexit 1\n")
  fake.chmod(0o755)
  env = {"PATH": f"{fake.parent}:/usr/bin:/bin", "HOME": str(tmp_path)}
  proc = subprocess.run(
    ["bash", str(ROOT / "experiments" / "gpu" / "land.sh"), str(tmp_path / "out")],
    env=env,
    capture_output=True,
    text=True,
    timeout=60,
  )
  assert proc.returncode == 2 and proc.stdout == ""
  assert proc.stderr.count("\n") == 1 and "cannot import c2net_jax" in proc.stderr
