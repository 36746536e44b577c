"""A job queue for machines lent briefly: each run takes the first unfinished jobs of an ordered
list, resumes each from its committed state, works until a time limit, and packs the new state.

For a GPU that comes for minutes at a time and may be taken back mid-run: a run is one command
(`c2net queue run JOBS --limit S --out DIR`) on a fresh copy of the repository; what comes back
(`DIR/<job>.tgz`, one per job it touched, with `queue.json` and `queue.log`) is unpacked into the
repository with `c2net queue land DIR` and committed, so the next run, on any machine, continues
from there. A run taken back loses only its own progress.

The job list (JSON, a list of objects, run in order):
  {"id": "humanoid-ppo-paper",                      a training job: `c2net train` with these
   "train": {"env": "humanoid", "algo": "ppo",      options (`overrides` as key=value, the env's
             "preset": "paper", "num_evals": 11},   `env_overrides` as env.key=value), stopped
                                                    with `--time-limit` and carried between runs as
   "baseline": "experiments/results/baselines/..."} a portable state (`c2net export --state`, PPO);
                                                    once finished, exported as a compact baseline
  {"id": "humanoid-ppo-paper-pipeline",              a pipeline job: `c2net pipeline ARGS --out
   "pipeline": ["--policy", "DIR", "--preset",       RUN` (stage-resumable), killed at its share of
                "paper", "--controls"],             the time and carried between runs as its run
   "results_dir": "experiments/results/paper/..."}  directory (without its transitions); once
                                                    finished, copied to `results_dir`
                                                    (only the files matching its "keep" globs,
                                                    e.g. ["summary.json", "stages/sweep-*/*.json"],
                                                    where it has them)
  {"id": "bench", "command": ["python3", "b.py"],   a command job: run once to its end (at most
   "results": ["benchmarks/results/b_*.json"],      `timeout_s`), started only with `min_s` left;
   "min_s": 300, "timeout_s": 500}                  its result files are packed
A training job with "seeds": [1, 2, ...] in place of "seed" (its "baseline" holding {seed}) trains
them side by side in one program (`c2net train --seeds`, resumed with `--resume DIR1 DIR2 ...`),
each seed carried and exported as a single-seed job is.
A job with "hold": "<reason>" is skipped (with its reason in the log) until the key is removed; one
with "after": [ids] waits until those jobs are done. A job whose last three attempts failed (an exit
code other than 0, or 124 at its time limit) is skipped until a run with `--retry`. A pipeline job
with "reuse": "<id>" (an earlier pipeline job) starts, when that job's run directory is still on
this machine from this run, from its stages up to the fit: the stochastic-policy pipeline of a
seed, whose collect, discover and fit are those of the deterministic one, then runs only its sweep
and report; with "reuse_min_s" it then starts with that much time left instead of its `min_s`.
A job with "xla_flags": "--xla_... --xla_..." runs its processes with those flags added to
XLA_FLAGS (e.g. flags that cut XLA's GPU compile time where compiling dominates a job).
Each job's state lives in `STATE/<id>/` (default `experiments/gpu/state/`): `status.json` (done or
not, the step reached, every attempt with its device, wall time and outcome, the device seconds
spent) and, for a training job between runs, `run/` (the portable state; `s<seed>/run/` per seed of
a job of stacked seeds, whose status.json also keeps each seed's step and whether it is done, the
job's step being the least of them). A job is done when its status says so (a pipeline that
stopped for good, its graph leaving nothing to correct, is done with the reason as `stopped`);
`c2net queue status JOBS` lists how far each got.
"""

from __future__ import annotations

import dataclasses
import datetime
import glob
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path
from typing import Any

from c2net_jax import storage
from c2net_jax.report.markdown import table
from c2net_jax.run_dir import RunDir

STATE = Path("experiments/gpu/state")
STATUS = "status.json"
# Seconds a run keeps back for packing its state and writing its record.
MARGIN_S = 30.0
# A training job starts only with this much left, and stops training this long before its share
# ends, to export its portable state. A finished run is exported as a compact baseline (its
# deterministic evaluations) only with `BASELINE_S` left; else the next run exports it.
TRAIN_MIN_S = 120.0
EXPORT_S = 45.0
BASELINE_S = 90.0
# The largest file a run brings back (a larger archive comes back in parts of this size), and the
# most a job's packed state should hold: it travels again, with the repository and the wheels, in
# the tree the next run is sent (64 MiB in all).
MAX_FILE_BYTES = 16 * 2**20
CARRY_BYTES = 24 * 2**20
# A job whose last this many attempts failed (an exit code other than 0, or 124 at its time limit)
# is skipped, so that a job failing where it stands does not take a share of every run; a run with
# `retry` tries it again.
MAX_FAILURES = 3


@dataclasses.dataclass(frozen=True)
class Job:
  """One entry of the job list (see the module docstring)."""

  id: str
  train: dict[str, Any] | None = None
  baseline: str | None = None
  command: tuple[str, ...] | None = None
  pipeline: tuple[str, ...] | None = None
  results_dir: str | None = None
  keep: tuple[str, ...] = ()
  results: tuple[str, ...] = ()
  min_s: float = TRAIN_MIN_S
  timeout_s: float | None = None
  hold: str | None = None  # why the job waits (skipped while set)
  after: tuple[str, ...] = ()  # jobs that must be done first
  reuse: str | None = None  # a pipeline job whose finished stages up to the fit this one shares
  reuse_min_s: float | None = None  # the min_s of a start from those stages
  xla_flags: str | None = None  # added to XLA_FLAGS for the job's processes

  @staticmethod
  def from_dict(d: Any, where: str) -> Job:
    if not isinstance(d, dict) or not isinstance(d.get("id"), str) or not d["id"]:
      raise ValueError(f"{where}: each job is an object with a non-empty string 'id'")
    jid = d["id"]
    if not all(c.isalnum() or c in "-_." for c in jid) or jid.startswith("."):
      raise ValueError(f"{where}: job id {jid!r} may hold only letters, digits, '-', '_' and '.'")
    known = {"id", "train", "baseline", "command", "pipeline", "results_dir", "keep", "results"}
    known |= {"min_s"}
    known |= {"timeout_s", "hold", "after", "note", "reuse", "reuse_min_s", "xla_flags"}
    if unknown := sorted(set(d) - known):
      raise ValueError(f"{where}: job {jid}: unknown keys {unknown} (known: {sorted(known)})")
    if sum(k in d for k in ("train", "command", "pipeline")) != 1:
      raise ValueError(f"{where}: job {jid} needs exactly one of 'train', 'command' and 'pipeline'")
    if "train" in d:
      t = d["train"]
      if not isinstance(t, dict) or not {"env", "algo", "preset"} <= set(t):
        raise ValueError(f"{where}: job {jid}: 'train' needs env, algo and preset")
      allowed = {"env", "algo", "preset", "seed", "num_evals", "eval_every", "overrides"}
      allowed |= {"env_overrides", "seeds"}
      if unknown := sorted(set(t) - allowed):
        raise ValueError(f"{where}: job {jid}: unknown train options {unknown}")
      if "seeds" in t:
        seeds = t["seeds"]
        ints = isinstance(seeds, list) and all(type(x) is int and x >= 0 for x in seeds)
        if "seed" in t or not ints or len(seeds) < 2 or len(set(seeds)) != len(seeds):
          raise ValueError(
            f"{where}: job {jid}: 'seeds' is a list of two or more different seeds, in place of "
            "'seed'"
          )
        if "{seed}" not in str(d.get("baseline")):
          raise ValueError(f"{where}: job {jid}: with 'seeds', 'baseline' holds {{seed}}")
      for key in ("overrides", "env_overrides"):
        if key in t and not (isinstance(t[key], dict) and all(t[key])):
          raise ValueError(f"{where}: job {jid}: '{key}' is an object of option names and values")
      if not isinstance(d.get("baseline"), str):
        raise ValueError(f"{where}: job {jid}: a training job names its 'baseline' directory")
    else:
      kind = "command" if "command" in d else "pipeline"
      cmd = d[kind]
      if not isinstance(cmd, list) or not cmd or not all(isinstance(a, str) for a in cmd):
        raise ValueError(f"{where}: job {jid}: '{kind}' is a non-empty list of strings")
      if kind == "pipeline" and ("--out" in cmd or not isinstance(d.get("results_dir"), str)):
        raise ValueError(
          f"{where}: job {jid}: a pipeline job names its 'results_dir' (and no --out of its own)"
        )
    if "reuse" in d and not ("pipeline" in d and isinstance(d["reuse"], str) and d["reuse"]):
      raise ValueError(f"{where}: job {jid}: 'reuse' names an earlier pipeline job (a job id)")
    if "reuse_min_s" in d and "reuse" not in d:
      raise ValueError(f"{where}: job {jid}: 'reuse_min_s' needs 'reuse'")
    flags = d.get("xla_flags")
    if "xla_flags" in d and not (
      isinstance(flags, str)
      and flags.split()
      and all(f.startswith("--xla_") for f in flags.split())
    ):
      raise ValueError(
        f"{where}: job {jid}: 'xla_flags' is a string of XLA flags, each starting with --xla_"
      )
    if "hold" in d and not (isinstance(d["hold"], str) and d["hold"]):
      raise ValueError(f"{where}: job {jid}: 'hold' is the reason it waits (a non-empty string)")
    for key in ("keep", "results", "after"):
      if key in d and not (isinstance(d[key], list) and all(isinstance(g, str) for g in d[key])):
        raise ValueError(f"{where}: job {jid}: '{key}' is a list of glob patterns")
    for key in ("min_s", "timeout_s", "reuse_min_s"):
      if key in d and not (isinstance(d[key], (int, float)) and d[key] > 0):
        raise ValueError(f"{where}: job {jid}: {key} must be a number of seconds > 0")
    return Job(
      id=jid,
      train=d.get("train"),
      baseline=d.get("baseline"),
      command=tuple(d["command"]) if "command" in d else None,
      pipeline=tuple(d["pipeline"]) if "pipeline" in d else None,
      results_dir=d.get("results_dir"),
      keep=tuple(d.get("keep", ())),
      results=tuple(d.get("results", ())),
      min_s=float(d.get("min_s", TRAIN_MIN_S)),
      timeout_s=float(d["timeout_s"]) if "timeout_s" in d else None,
      hold=d.get("hold"),
      after=tuple(d.get("after", ())),
      reuse=d.get("reuse"),
      reuse_min_s=float(d["reuse_min_s"]) if "reuse_min_s" in d else None,
      xla_flags=flags,
    )


def read_jobs(path: str | Path) -> list[Job]:
  """The job list at `path`, validated (unique ids)."""
  path = Path(path)
  try:
    raw = json.loads(path.read_text())
  except FileNotFoundError:
    raise FileNotFoundError(f"{path}: no such job list") from None
  except (ValueError, UnicodeDecodeError) as e:
    raise ValueError(f"{path}: not a JSON job list ({e})") from None
  if not isinstance(raw, list) or not raw:
    raise ValueError(f"{path}: a job list is a non-empty JSON list of jobs")
  jobs = [Job.from_dict(d, str(path)) for d in raw]
  ids = [j.id for j in jobs]
  if dupes := sorted({i for i in ids if ids.count(i) > 1}):
    raise ValueError(f"{path}: job ids repeat: {dupes}")
  for i, j in enumerate(jobs):
    if unknown := sorted(set(j.after) - set(ids[:i])):
      raise ValueError(f"{path}: job {j.id} comes after {unknown}, which are not earlier jobs")
    if j.reuse is not None and not any(e.id == j.reuse and e.pipeline for e in jobs[:i]):
      raise ValueError(
        f"{path}: job {j.id} reuses {j.reuse!r}, which is not an earlier pipeline job"
      )
  return jobs


def read_status(root: Path, state: Path, job: Job) -> dict[str, Any]:
  path = root / state / job.id / STATUS
  if not path.is_file():
    return {"id": job.id, "done": False, "attempts": [], "device_s": 0.0}
  return storage.read_json(path)


def failures(status: dict[str, Any]) -> tuple[int, int | None]:
  """How many of a job's latest attempts failed in a row (`MAX_FAILURES`), and the exit code of
  the last."""
  n, code = 0, None
  for a in reversed(status.get("attempts", [])):
    codes = [a[k] for k in ("rc", "train_rc", "export_rc") if a.get(k) not in (None, 0, 124)]
    if a.get("finished") or not codes:
      break
    n, code = n + 1, codes[0] if code is None else code
  return n, code


def _device() -> str:
  try:
    import jax

    return jax.devices()[0].device_kind
  except Exception as e:  # a broken backend still lets the run record what it tried
    return f"unknown ({type(e).__name__})"


def _now() -> str:
  return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


class _Log:
  def __init__(self, path: Path):
    self.path = path

  def __call__(self, line: str) -> None:
    line = f"[{time.strftime('%H:%M:%S')}] {line}"
    print(line, flush=True)
    with open(self.path, "a") as f:
      f.write(line + "\n")


def _cli(*args: str) -> list[str]:
  return [sys.executable, "-m", "c2net_jax.cli", *args]


def _call(
  argv: list[str], timeout: float, log: _Log, cwd: Path, xla_flags: str | None = None
) -> int:
  """Runs `argv` with its output in the log; its exit code (124 if it ran past `timeout`).
  `xla_flags`: added to XLA_FLAGS for this process."""
  env, shown = None, " ".join(argv)
  if xla_flags:
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} {xla_flags}".strip())
    shown = f"XLA_FLAGS+={xla_flags!r} {shown}"
  log(f"$ {shown}  (at most {timeout:.0f} s)")
  with open(log.path, "a") as out:
    proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=cwd, env=env)
    try:
      return proc.wait(timeout=max(timeout, 1.0))
    except subprocess.TimeoutExpired:
      proc.terminate()
      try:
        proc.wait(timeout=20)
      except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
      return 124


def _train_argv(job: Job, run: Path, seeds: list[int] | None = None) -> list[str]:
  """`c2net train` for a fresh start of `job` into `run`; of `seeds` side by side (two or more),
  `run` holding {seed}, or of one seed in place of the job's."""
  t = job.train
  argv = ["train", "--env", t["env"], "--algo", t["algo"], "--preset", t["preset"]]
  if seeds is not None and len(seeds) > 1:
    argv += ["--seeds", ",".join(map(str, seeds))]
  else:
    argv += ["--seed", str(seeds[0] if seeds else t.get("seed", 0))]
  argv += ["--num-evals", str(t.get("num_evals", 11))]
  if t.get("eval_every") is not None:
    argv += ["--eval-every", str(t["eval_every"])]
  overrides = dict(t.get("overrides") or {})
  overrides |= {f"env.{k}": v for k, v in (t.get("env_overrides") or {}).items()}
  return _cli(*argv, "--out", str(run), *(f"{k}={json.dumps(v)}" for k, v in overrides.items()))


def _train_job(job: Job, root: Path, state: Path, work: Path, deadline: float, log: _Log) -> dict:
  """One attempt at a training job, ending by `deadline` (perf_counter); its record. Trains to
  `EXPORT_S` before the deadline, then writes the portable state into STATE/<id>/run, or, once
  finished, the compact baseline (and drops the portable state)."""
  jdir = root / state / job.id
  run = work / job.id
  shutil.rmtree(run, ignore_errors=True)
  if (jdir / "run").is_dir():  # resume from the committed state
    shutil.copytree(jdir / "run", run)
    from_step, argv = _step(run), _cli("train", "--resume", str(run))
  else:
    from_step, argv = 0, _train_argv(job, run)
  train_s = deadline - time.perf_counter() - EXPORT_S
  rc = _call([*argv, "--time-limit", f"{train_s:.0f}"], train_s + 60.0, log, root, job.xla_flags)
  attempt: dict[str, Any] = {"from_step": from_step, "train_rc": rc}
  if not (run / "run.json").is_file():  # stopped at its time limit, or killed
    _carry_state(run, jdir / "run", root, log)
    attempt["to_step"] = _step(jdir / "run") if (jdir / "run").is_dir() else from_step
    return attempt
  attempt["to_step"] = storage.read_json(run / "run.json")["final_step"]
  left = deadline - time.perf_counter()
  if left < BASELINE_S:
    log(f"{job.id}: trained; {left:.0f} s left, too little to export its baseline (next run)")
    _keep_finished(run, jdir / "run")
    return attempt
  dest = root / job.baseline
  shutil.rmtree(dest, ignore_errors=True)
  rc = _call(_cli("export", str(run), "--out", str(dest)), left, log, root)
  attempt["export_rc"] = rc
  if rc == 0:
    shutil.rmtree(jdir / "run", ignore_errors=True)
    attempt["finished"] = True
  else:  # trained but not exported: keep the finished run (params only) for the next attempt
    _keep_finished(run, jdir / "run")
  return attempt


def _carry_state(run: Path, keep: Path, root: Path, log: _Log) -> None:
  """The portable state of the stopped `run` (`c2net export --state`) into `keep`, in place of the
  state carried before, which stays where the export fails (or `run` has no checkpoint). The export
  runs in its own process, as training does: loading checkpoints here would start JAX on the device
  in the queue's process and hold its memory while the next job trains."""
  if not _resume_steps(run):
    return
  new = keep.with_name("run.new")
  shutil.rmtree(new, ignore_errors=True)
  new.parent.mkdir(parents=True, exist_ok=True)
  if _call(_cli("export", str(run), "--out", str(new), "--state"), 120.0, log, root) == 0:
    shutil.rmtree(keep, ignore_errors=True)
    os.replace(new, keep)


@dataclasses.dataclass(frozen=True)
class _Seed:
  """One seed of a job of stacked seeds: its carried state, its run directory while it trains and
  its baseline."""

  seed: int
  keep: Path  # STATE/<id>/s<seed>/run
  run: Path  # <work>/<id>/s<seed>
  baseline: Path


def _seeds(job: Job, root: Path, state: Path, work: Path) -> list[_Seed]:
  return [
    _Seed(
      s,
      root / state / job.id / f"s{s}" / "run",
      work / job.id / f"s{s}",
      root / job.baseline.replace("{seed}", str(s)),
    )
    for s in job.train["seeds"]
  ]


def _train_seeds_job(
  job: Job, root: Path, state: Path, work: Path, deadline: float, log: _Log
) -> dict:
  """One attempt at a training job of stacked seeds (`"seeds"`), ending by `deadline`: seeds
  trained but not exported get their baselines; the others train side by side (`c2net train
  --seeds`, or `--resume DIR1 DIR2 ...` from their carried states), to `EXPORT_S` before the
  deadline; then each seed is carried as a single-seed job is: its portable state in
  STATE/<id>/s<seed>/run, or, finished, its baseline. Its record: every seed's steps and outcome
  (`seeds`), their least step (`from_step`, `to_step`), finished once every seed is."""
  status = read_status(root, state, job)
  done = {int(s) for s, v in status.get("seeds", {}).items() if v.get("done")}
  todo = [u for u in _seeds(job, root, state, work) if u.seed not in done]
  per_seed: dict[str, dict[str, Any]] = {}
  for u in todo:  # trained, not yet exported
    if (u.keep / "run.json").is_file():
      per_seed[str(u.seed)] = _export_seed(u, root, deadline, log)
  going = [u for u in todo if str(u.seed) not in per_seed and u.keep.is_dir()]
  fresh = [u for u in todo if str(u.seed) not in per_seed and not u.keep.is_dir()]
  if going:  # seeds started together stay together; one left behind (a failed export) goes alone
    steps = [_step(u.keep) for u in going]
    going = [u for u, s in zip(going, steps) if s == max(set(steps), key=steps.count)]
  group = going or fresh
  attempt: dict[str, Any] = {}
  train_s = deadline - time.perf_counter() - EXPORT_S
  if group and train_s > 0:
    for u in group:
      shutil.rmtree(u.run, ignore_errors=True)
    if going:
      for u in group:
        shutil.copytree(u.keep, u.run)
      argv = _cli("train", "--resume", *(str(u.run) for u in group))
    else:
      pattern = work / job.id / "s{seed}"
      argv = _train_argv(job, pattern, [u.seed for u in group])
      if len(group) == 1:
        argv[argv.index(str(pattern))] = str(group[0].run)
    from_steps = {u.seed: _step(u.run) if going else 0 for u in group}
    limit = f"{max(train_s, 1.0):.0f}"  # the first epoch of a fresh start always runs
    attempt["train_rc"] = _call(
      [*argv, "--time-limit", limit], train_s + 60.0, log, root, job.xla_flags
    )
    for u in group:
      rec: dict[str, Any] = {"from_step": from_steps[u.seed]}
      if not (u.run / "run.json").is_file():  # stopped at its time limit, or killed
        _carry_state(u.run, u.keep, root, log)
        rec["to_step"] = _step(u.keep) if u.keep.is_dir() else rec["from_step"]
      else:
        rec["to_step"] = storage.read_json(u.run / "run.json")["final_step"]
        _keep_finished(u.run, u.keep)
        exported = _export_seed(u, root, deadline, log)
        rec.update({k: v for k, v in exported.items() if k in ("export_rc", "finished")})
      per_seed[str(u.seed)] = rec
  seeds = {**status.get("seeds", {})}
  for s, rec in per_seed.items():
    seeds[s] = {"step": rec["to_step"], "done": bool(rec.get("finished"))}
  steps = [seeds.get(str(s), {}).get("step", 0) for s in job.train["seeds"]]
  from_steps = [per_seed[s]["from_step"] for s in per_seed] or [min(steps)]
  return {
    **attempt,
    "seeds": per_seed,
    "from_step": min(from_steps),
    "to_step": min(steps),
    "seed_status": seeds,
    "finished": all(v.get("done") for v in seeds.values()) and len(seeds) == len(steps),
  }


def _export_seed(u: _Seed, root: Path, deadline: float, log: _Log) -> dict[str, Any]:
  """The finished run of seed `u`, kept in its state, exported as its baseline when `BASELINE_S`
  are left (its state then dropped); else left for the next attempt."""
  step = storage.read_json(u.keep / "run.json")["final_step"]
  rec: dict[str, Any] = {"from_step": step, "to_step": step}
  left = deadline - time.perf_counter()
  if left < BASELINE_S:
    log(f"seed {u.seed}: trained; {left:.0f} s left, too little to export its baseline (next run)")
    return rec
  shutil.rmtree(u.baseline, ignore_errors=True)
  rc = _call(_cli("export", str(u.keep), "--out", str(u.baseline)), left, log, root)
  rec["export_rc"] = rc
  if rc == 0:
    shutil.rmtree(u.keep.parent)
    rec["finished"] = True
  return rec


def _keep_finished(run: Path, dest: Path) -> None:
  """The finished `run` as the next attempt needs it to export its baseline: its records and its
  final and snapshot checkpoints, params only (`baseline.compact_checkpoint`)."""
  from c2net_jax.training import export as baseline

  info = storage.read_json(run / "run.json")
  keep = {int(info["final_step"])} | {int(s) for s in info["snapshots"].values() if s is not None}
  shutil.rmtree(dest, ignore_errors=True)
  (dest / "checkpoints").mkdir(parents=True)
  for name in (*baseline.COPIED, "run.json"):
    shutil.copyfile(run / name, dest / name)
  for step in sorted(keep):
    name = f"{step:012d}"
    baseline.compact_checkpoint(
      run / "checkpoints" / name, dest / "checkpoints" / name, info["algo"]
    )
  storage.write_json(dest / "run.json", {**info, "checkpoint_steps": sorted(keep)})


def _export_finished(job: Job, root: Path, state: Path, deadline: float, log: _Log) -> dict:
  run = root / state / job.id / "run"
  dest = root / job.baseline
  shutil.rmtree(dest, ignore_errors=True)
  rc = _call(
    _cli("export", str(run), "--out", str(dest)), deadline - time.perf_counter(), log, root
  )
  step = storage.read_json(run / "run.json")["final_step"]
  attempt = {"from_step": step, "to_step": step, "export_rc": rc, "finished": rc == 0}
  if rc == 0:
    shutil.rmtree(run)
  return attempt


def _resume_steps(run: Path) -> list[int]:
  from c2net_jax.training import checkpoint as loop_checkpoint

  return loop_checkpoint.resume_steps(run / "checkpoints")


def _step(run: Path) -> int:
  steps = _resume_steps(run)
  return steps[-1] if steps else 0


def _pipeline_job(job: Job, root: Path, state: Path, work: Path, deadline: float, log: _Log):
  """One attempt at a pipeline job by `deadline`: the run continues from its carried directory (its
  finished stages are skipped), is killed at the deadline less `EXPORT_S` if still running, and is
  carried on without its transitions (nor, until the NCM is fitted and the sweep has drawn its
  controls, its collect, discover and fit stages); finished, it goes to `results_dir`. A run that
  stopped for good (its graph leaves nothing to correct: `RunDir.stopped_json`) is finished too,
  its `stopped.json` in `results_dir`, so that seed is tabulated as stopped and never retried."""
  jdir = root / state / job.id
  run = work / job.id
  shutil.rmtree(run, ignore_errors=True)
  resumed = (jdir / "run").is_dir()
  reused = None
  if resumed:
    shutil.copytree(jdir / "run", run)
  elif _starts_from_reuse(job, root, state, work):
    # Its stages up to the fit, transitions included, as this run left them: the pipeline skips
    # those whose keys match (the sweep's policy mode, say, keys only the sweep and the report).
    shared = shutil.ignore_patterns("sweep-*", "report-*", "summary.*", "report.html", "*.png")
    shutil.copytree(work / job.reuse, run, ignore=shared)
    reused = job.reuse
    log(f"{job.id}: starts from the stages {job.reuse} finished in this run")
  seconds = deadline - time.perf_counter() - EXPORT_S
  rc = _call(_cli("pipeline", *job.pipeline, "--out", str(run)), seconds, log, root, job.xla_flags)
  done = sorted(p.parent.name.split("-")[0] for p in run.glob("stages/*/done.json"))
  attempt: dict[str, Any] = {"resumed": resumed, "rc": rc, "stages_done": done}
  if reused:
    attempt["reused"] = reused
  # Not carried: the transitions (too large to travel: 41 MB for humanoid's 20,000), so before the
  # NCM is fitted the collect and discover stages are run again (about a minute on a GPU), and an
  # unfinished fit starts over; so too before the sweep has drawn its placebo controls, two of
  # which (regression, random-graph) are fitted on the transitions; a trained policy's loop states
  # once its training is done.
  from c2net_jax.training import checkpoint as loop_checkpoint

  spent = ["transitions.npz"]
  drawn = "--controls" not in job.pipeline or any(run.glob("stages/sweep-*/weightings.json"))
  if not any(run.glob("stages/fit-*/done.json")) or not drawn:
    spent += ["collect-*", "discover-*", "fit-*"]
  if any(run.glob("stages/train-*/done.json")):
    spent += [loop_checkpoint.LOOP_STATE, loop_checkpoint.PORTABLE_STATE]
  ignore = shutil.ignore_patterns(*spent)
  stopped = RunDir(run).stopped_json
  if rc != 0 and stopped.is_file():  # nothing to correct: a result, which a rerun would repeat
    attempt["stopped"] = storage.read_json(stopped)["error"]
    log(f"{job.id}: stopped for good: {attempt['stopped']}")
  if ((run / "summary.json").is_file() and rc == 0) or "stopped" in attempt:
    dest = root / job.results_dir
    shutil.rmtree(dest, ignore_errors=True)
    if job.keep:
      keep = (*job.keep, stopped.name)
      for f in sorted({p for pattern in keep for p in run.glob(pattern) if p.is_file()}):
        (dest / f.relative_to(run)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest / f.relative_to(run))
    else:
      shutil.copytree(run, dest, ignore=ignore)
    shutil.rmtree(jdir / "run", ignore_errors=True)
    attempt["finished"] = True
  elif run.is_dir():
    shutil.rmtree(jdir / "run", ignore_errors=True)
    shutil.copytree(run, jdir / "run", ignore=ignore)
  return attempt


def _has_transitions_and_fit(run: Path) -> bool:
  """Whether the pipeline run at `run` has fitted its NCM and still holds its transitions."""
  return any(run.glob("stages/fit-*/done.json")) and any(
    run.glob("stages/collect-*/transitions.npz")
  )


def _starts_from_reuse(job: Job, root: Path, state: Path, work: Path) -> bool:
  """Whether pipeline job `job`, carrying no run of its own, starts from the stages its `reuse` job
  left on this machine (`_pipeline_job`)."""
  return (
    job.reuse is not None
    and not (root / state / job.id / "run").is_dir()
    and _has_transitions_and_fit(work / job.reuse)
  )


def _command_job(job: Job, root: Path, deadline: float, log: _Log) -> dict:
  seconds = deadline - time.perf_counter()
  rc = _call(list(job.command), min(seconds, job.timeout_s or seconds), log, root, job.xla_flags)
  return {"rc": rc, "finished": rc == 0}


def _pack(
  job: Job, root: Path, state: Path, out: Path, log: _Log, exported: tuple[str, ...] = ()
) -> list[Path]:
  """`out/<id>.tgz` (or, over `MAX_FILE_BYTES`, its parts `out/<id>.tgz.partNN`): the job's state
  directory, its results and (once finished) its baseline, as paths relative to the repository
  root; for stacked seeds, the baselines of the seeds `exported` by this attempt."""
  paths = [state / job.id]
  for pattern in job.results:
    paths += [Path(p).relative_to(root) for p in sorted(glob.glob(str(root / pattern)))]
  status = storage.read_json(root / state / job.id / STATUS)
  done_dirs = [job.baseline, job.results_dir] if status.get("done") else []
  if job.train is not None and "seeds" in job.train:  # the baselines exported by this attempt
    done_dirs = [job.baseline.replace("{seed}", s) for s in exported]
  for done_dir in done_dirs:
    if done_dir and (root / done_dir).is_dir():
      paths.append(Path(done_dir))
  tgz = out / f"{job.id}.tgz"
  # A run killed while packing leaves the temporary file; the next pack replaces it.
  tmp = out / f".{job.id}.tgz.tmp"
  with tarfile.open(tmp, "w:gz") as tar:
    for p in paths:
      tar.add(root / p, arcname=str(p))
  for old in [tgz, *out.glob(f"{job.id}.tgz.part*")]:
    old.unlink(missing_ok=True)
  size = tmp.stat().st_size
  if size <= MAX_FILE_BYTES:
    os.replace(tmp, tgz)
    parts = [tgz]
  else:  # files come back at most MAX_FILE_BYTES each: `land` joins the parts
    parts = []
    with open(tmp, "rb") as f:
      while chunk := f.read(MAX_FILE_BYTES):
        part = out / f"{job.id}.tgz.part{len(parts):02d}"
        storage.atomic_write_bytes(part, chunk)
        parts.append(part)
    tmp.unlink()
  names = ", ".join(p.name for p in parts)
  log(f"{job.id}: packed {names} ({size / 2**20:.1f} MiB: {', '.join(map(str, paths))})")
  if size > CARRY_BYTES:
    log(
      f"{job.id}: warning: {size / 2**20:.1f} MiB is more than the {CARRY_BYTES // 2**20} MiB a"
      " job's state may take in the tree the next run is sent"
    )
  return parts


def run(
  jobs_file: str | Path,
  limit_s: float,
  out: str | Path,
  *,
  root: str | Path = ".",
  state: str | Path = STATE,
  work: str | Path = "runs/queue",
  only: tuple[str, ...] = (),
  retry: bool = False,
) -> dict[str, Any]:
  """One run of the queue (see the module docstring): the first unfinished jobs, in order, each
  started only when its minimum time is left, until `limit_s` seconds (less `MARGIN_S`) are spent;
  with `only`, just the jobs of those ids (for a run too short for the job at the head). A job whose
  last `MAX_FAILURES` attempts failed is skipped unless `retry`. Writes
  `out/<job>.tgz` (or its parts) for every job it touched, `out/queue.json` (what each attempt did)
  and `out/queue.log`; returns the record."""
  t_run = time.perf_counter()
  root, state, out = Path(root).resolve(), Path(state), Path(out)
  work = (root / work) if not Path(work).is_absolute() else Path(work)
  if state.is_absolute():
    raise ValueError(f"--state {state}: a path relative to the repository root")
  jobs = read_jobs(root / jobs_file if not Path(jobs_file).is_absolute() else jobs_file)
  if unknown := sorted(set(only) - {j.id for j in jobs}):
    raise ValueError(f"{jobs_file}: no job {', '.join(unknown)} (--only)")
  if not limit_s > MARGIN_S:
    raise ValueError(f"--limit must be more than {MARGIN_S:.0f} s, got {limit_s}")
  out.mkdir(parents=True, exist_ok=True)
  work.mkdir(parents=True, exist_ok=True)
  log = _Log(out / "queue.log")
  device = _device()
  log(f"queue {jobs_file}: {len(jobs)} jobs, limit {limit_s:.0f} s, device {device}")
  by_id = {j.id: j for j in jobs}
  record: dict[str, Any] = {"device": device, "limit_s": limit_s, "started": _now(), "attempts": []}
  for job in jobs:
    status = read_status(root, state, job)
    if status.get("done") or (only and job.id not in only):
      continue
    if job.hold:
      log(f"{job.id}: held ({job.hold})")
      continue
    if waiting := [a for a in job.after if not read_status(root, state, by_id[a]).get("done")]:
      log(f"{job.id}: waits for {', '.join(waiting)}")
      continue
    failed, code = failures(status)
    if failed >= MAX_FAILURES and not retry:
      log(
        f"{job.id}: its last {failed} attempts failed (exit code {code}; their output is in the "
        "queue.log they came back with): skipped until a run with --retry"
      )
      continue
    left = limit_s - MARGIN_S - (time.perf_counter() - t_run)
    reusing = job.reuse_min_s is not None and _starts_from_reuse(job, root, state, work)
    need = job.reuse_min_s if reusing else job.min_s
    if left < need:
      log(f"{job.id}: {left:.0f} s left, it needs {need:.0f}: not started")
      continue
    log(f"{job.id}: starting with {left:.0f} s left")
    t0, started = time.perf_counter(), _now()
    (root / state / job.id).mkdir(parents=True, exist_ok=True)
    if job.train is not None and "seeds" in job.train:
      attempt = _train_seeds_job(job, root, state, work, t0 + left, log)
    elif job.train is not None:
      if (root / state / job.id / "run" / "run.json").is_file():  # trained, not yet exported
        attempt = _export_finished(job, root, state, t0 + left, log)
      else:
        attempt = _train_job(job, root, state, work, t0 + left, log)
    elif job.pipeline is not None:
      attempt = _pipeline_job(job, root, state, work, t0 + left, log)
    else:
      attempt = _command_job(job, root, t0 + left, log)
    attempt = {
      "started": started,
      "device": device,
      "wall_s": round(time.perf_counter() - t0, 1),
      **({"xla_flags": job.xla_flags} if job.xla_flags else {}),
      **attempt,
    }
    status["attempts"] = [*status.get("attempts", []), attempt]
    status["device_s"] = round(sum(a["wall_s"] for a in status["attempts"]), 1)
    status["done"] = bool(attempt.get("finished"))
    if "stopped" in attempt:
      status["stopped"] = attempt["stopped"]
    if job.train is not None:
      status["step"] = attempt.get("to_step", status.get("step", 0))
      status["num_timesteps"] = _budget(root, state, job, work) or status.get("num_timesteps")
      if "seed_status" in attempt:  # per seed; `step` is the least of them
        status["seeds"] = attempt.pop("seed_status")
    storage.write_json(root / state / job.id / STATUS, status)
    log(f"{job.id}: {'done' if status['done'] else 'not done'} after {attempt['wall_s']:.0f} s")
    exported = tuple(k for k, v in attempt.get("seeds", {}).items() if v.get("finished"))
    _pack(job, root, state, out, log, exported)
    record["attempts"].append({"id": job.id, **attempt})
  record["wall_s"] = round(time.perf_counter() - t_run, 1)
  storage.write_json(out / "queue.json", record)
  return record


def _budget(root: Path, state: Path, job: Job, work: Path) -> int | None:
  dirs = [work / job.id, root / state / job.id / "run"]
  if "seeds" in job.train:
    dirs = [d for u in _seeds(job, root, state, work) for d in (u.run, u.keep)]
  for d in dirs:
    if (d / "config.json").is_file():
      return int(storage.read_json(d / "config.json")["brax_kwargs"]["num_timesteps"])
  return None


def land(out: str | Path, *, root: str | Path = ".") -> list[str]:
  """Unpacks what a run wrote (`out/*.tgz`) into the repository at `root`: every directory an
  archive holds whole (a job's state, a baseline) replaces the one there, and its result files are
  written in place. Returns the paths written."""
  root, out = Path(root).resolve(), Path(out)
  archives = sorted(out.glob("*.tgz")) + sorted(
    {p.with_suffix("") for p in out.glob("*.tgz.part*")}
  )
  if not archives:
    raise FileNotFoundError(f"{out}: no job archives (*.tgz) to land")
  written: list[str] = []
  for tgz in archives:
    with _open_archive(tgz) as tar:
      members = tar.getmembers()
      for m in members:
        p = Path(m.name)
        if p.is_absolute() or ".." in p.parts or not (m.isfile() or m.isdir()):
          raise ValueError(f"{tgz}: refusing member {m.name!r}")
      tops = _top_dirs(members)
      dirs = {Path(m.name) for m in members if m.isdir()}
      files = [Path(m.name) for m in members if m.isfile() and Path(m.name).parent not in dirs]
      for d in tops:
        shutil.rmtree(root / d, ignore_errors=True)
      tar.extractall(root, filter="data")
      written += [str(p) for p in (*tops, *files)]
  return written


def _open_archive(tgz: Path) -> tarfile.TarFile:
  """`tgz`, or the archive its parts `tgz.part00`, `tgz.part01`, ... make, joined in order (a
  missing part is an error: the joined stream would not end where gzip expects)."""
  if tgz.is_file():
    return tarfile.open(tgz)
  parts = sorted(tgz.parent.glob(f"{tgz.name}.part*"))
  numbers = [p.name.rsplit(".part", 1)[1] for p in parts]
  if numbers != [f"{i:02d}" for i in range(len(parts))]:
    raise ValueError(f"{tgz}: parts {', '.join(numbers)}; expected 00 to {len(parts) - 1:02d}")
  return tarfile.open(fileobj=io.BytesIO(b"".join(p.read_bytes() for p in parts)))


def _top_dirs(members: list[tarfile.TarInfo]) -> list[Path]:
  """The directories added whole to an archive (those whose parent is not itself a member)."""
  dirs = {Path(m.name) for m in members if m.isdir()}
  return sorted(d for d in dirs if d.parent not in dirs)


def status_table(
  jobs_file: str | Path, *, root: str | Path = ".", state: str | Path = STATE
) -> str:
  """A markdown table of every job: done or how far it got, attempts and device seconds spent."""
  root = Path(root)
  rows = []
  for job in read_jobs(root / jobs_file):
    s = read_status(root, Path(state), job)
    progress = "-"
    if job.train is not None and s.get("num_timesteps"):
      progress = f"{s.get('step', 0):,} / {s['num_timesteps']:,} steps"
      if "seeds" in job.train:  # the least step of its seeds
        finished = sum(bool(v.get("done")) for v in s.get("seeds", {}).values())
        n = len(job.train["seeds"])
        progress += f" (least of {n} seeds; {finished} done)"
    devices = sorted({a.get("device", "?") for a in s.get("attempts", [])})
    done, failed = ("held" if job.hold else "no"), failures(s)[0]
    if s.get("done"):
      done = "stopped" if s.get("stopped") else "yes"
    elif failed >= MAX_FAILURES:
      done = f"failed {failed} times"
    attempts, device_s = len(s.get("attempts", [])), f"{s.get('device_s', 0):.0f}"
    rows.append((job.id, done, progress, attempts, device_s, ", ".join(devices) or "-"))
  return "\n".join(table("job | done | progress | attempts | device s | devices", rows))
