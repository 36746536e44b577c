"""Wall time of several training seeds' pipelines run one at a time and side by side on the CPU
(`experiments/seed_replication.py --jobs N`).

A `c2net pipeline` on the CPU keeps about one core busy (its compiles and its small-batch steps run
on one thread), so on a machine of a few cores two seeds' pipelines in two processes finish sooner
than one after the other. Each `--jobs` value runs the same seeds from scratch (training included)
with a compilation cache of its own, so neither reuses the other's compiles:

    python benchmarks/seed_jobs.py --env causal_chain --algo ppo --seeds 0 1 --jobs 1 2

Writes benchmarks/results/seed_jobs_cpu.json (or --out): per `--jobs` value the wall time, each
seed's pipeline seconds, and whether its seed rows equal those of the first value's (they should:
each pipeline computes alone what it computes side by side).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def run(env: str, algo: str, seeds: list[int], jobs: int, work: Path) -> dict:
  """One `seed_replication.py` over `seeds` with `--jobs jobs` in `work`, from scratch."""
  from c2net_jax import storage

  cache = work / "cache"
  environ = {**os.environ, "C2NET_JAX_CACHE": str(cache), "JAX_COMPILATION_CACHE_DIR": str(cache)}
  cmd = [sys.executable, str(ROOT / "experiments/seed_replication.py"), "--envs", env]
  cmd += ["--algos", algo, "--preset", "smoke", "--seeds", *map(str, seeds), "--jobs", str(jobs)]
  cmd += ["--runs", str(work / "runs"), "--results", str(work / "results")]
  t0 = time.perf_counter()
  proc = subprocess.run(cmd, cwd=ROOT, env=environ, capture_output=True, text=True)
  wall = time.perf_counter() - t0
  if proc.returncode != 0:
    raise SystemExit(f"seed_jobs.py: error: --jobs {jobs} failed:\n{proc.stderr[-2000:]}")
  per_seed = {
    int(m.group(1)): float(m.group(2))
    for m in re.finditer(r"seed (\d+): rc 0 after (\d+) s", proc.stdout)
  }
  rows = storage.read_json(work / "results" / f"{env}-{algo}-smoke" / "seeds.json")["rows"]
  return {"jobs": jobs, "wall_s": wall, "pipeline_s": per_seed, "rows": rows}


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--env", default="causal_chain")
  p.add_argument("--algo", default="ppo")
  p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
  p.add_argument("--jobs", nargs="+", type=int, default=[1, 2])
  p.add_argument("--out", default=None)
  args = p.parse_args()
  if min(args.jobs) < 1 or len(args.seeds) < 2:
    p.exit(2, f"{p.prog}: error: --jobs values must be at least 1, and --seeds two or more\n")
  from _timing import results_path

  from c2net_jax import storage

  results = []
  with tempfile.TemporaryDirectory() as tmp:
    for jobs in args.jobs:
      r = run(args.env, args.algo, args.seeds, jobs, Path(tmp) / f"jobs-{jobs}")
      print(f"--jobs {jobs}: {r['wall_s']:.1f} s, pipelines {r['pipeline_s']}", flush=True)
      results.append(r)
  first = results[0]["rows"]
  out = {
    "env": args.env,
    "algo": args.algo,
    "preset": "smoke",
    "seeds": args.seeds,
    "cpu_count": os.cpu_count(),
    "note": "wall time of seed_replication.py over the seeds, training included, each --jobs "
    "value from scratch with its own compilation cache",
    "runs": [
      {
        "jobs": r["jobs"],
        "wall_s": r["wall_s"],
        "pipeline_s": r["pipeline_s"],
        "speedup_vs_first": results[0]["wall_s"] / r["wall_s"],
        "rows_equal_first": r["rows"] == first,
      }
      for r in results
    ],
  }
  path = results_path(args.out, "seed_jobs_cpu")
  storage.write_json(path, out)
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
