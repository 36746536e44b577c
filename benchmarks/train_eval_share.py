"""The share of a `c2net train` run's wall time spent in its training-time evaluations.

Each run is the CLI itself (`python -m c2net_jax.cli train ...`, as the pipeline's train stage trains)
in a subprocess, timed from start to exit. The evaluations' seconds are the run's `eval/walltime`
(Brax's evaluator at step 0 and after the evaluated epochs, its compilation included); the share is
those seconds over the process's wall time (the final deterministic return, `final_return`, counts
as wall time, not as evaluation). `--code-roots A B` runs checkouts A and B in turn, alternated
`--repeats` times, so that two versions are compared in the same conditions on a shared machine.

    nice -n 10 python benchmarks/train_eval_share.py --env hopper --algo ppo --preset smoke
    python benchmarks/train_eval_share.py --env hopper --preset paper -- --num-evals 3 num_timesteps=10000000

Arguments after `--` go to `c2net train` unchanged. Writes
benchmarks/results/train_eval_share_<env>_<algo>_<preset>_<device>.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _timing import results_path  # noqa: E402


def measure(
  code_root: Path, env: str, algo: str, preset: str, extra: list[str], work: Path
) -> dict:
  """One `c2net train` run of the code under `code_root`: wall time, evaluation time and their ratio."""
  out = work / f"run-{time.time_ns()}"
  cmd = [sys.executable, "-m", "c2net_jax.cli", "train", "--env", env, "--algo", algo]
  cmd += ["--preset", preset, "--out", str(out), *extra]
  path = [str(code_root), *filter(None, [os.environ.get("PYTHONPATH")])]
  environ = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
  load_before = os.getloadavg()[0]
  t0 = time.perf_counter()
  proc = subprocess.run(cmd, cwd=code_root, env=environ, capture_output=True, text=True)
  wall = time.perf_counter() - t0
  if proc.returncode != 0:
    raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
  rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
  run = json.loads((out / "run.json").read_text())
  evals = [r for r in rows if "eval/epoch_eval_time" in r]
  eval_s = sum(r["eval/epoch_eval_time"] for r in evals)
  timing = (run.get("final_return") or {}).get("timing", {})
  shutil.rmtree(out, ignore_errors=True)
  return {
    "code_root": str(code_root),
    "device": run.get("device"),
    "wall_s": round(wall, 2),
    "run_wall_s": round(run["wall_s"], 2),
    "evaluations": len(evals),
    "eval_s": round(eval_s, 2),
    "first_eval_s": round(evals[0]["eval/epoch_eval_time"], 2) if evals else None,
    "training_s": round(rows[-1].get("training/walltime", 0.0), 2),
    "epochs": sum(1 for r in rows if "training/sps" in r),
    "final_return_s": round(timing.get("compile_s", 0.0) + timing.get("run_s", 0.0), 2),
    "eval_share": round(eval_s / wall, 4),
    "final_step": run["final_step"],
    "loadavg_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
  }


def summary(rows: list[dict]) -> dict[str, dict]:
  """Per code root: the mean eval share and the runs' shares."""
  out: dict[str, dict] = {}
  for row in rows:
    out.setdefault(row["code_root"], {"eval_share": []})["eval_share"].append(row["eval_share"])
  for v in out.values():
    v["mean_eval_share"] = round(sum(v["eval_share"]) / len(v["eval_share"]), 4)
  return out


def main() -> None:
  argv = sys.argv[1:]
  extra = argv[argv.index("--") + 1 :] if "--" in argv else []
  argv = argv[: argv.index("--")] if "--" in argv else argv
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--env", default="hopper")
  p.add_argument("--algo", default="ppo")
  p.add_argument("--preset", default="smoke")
  p.add_argument("--code-roots", nargs="+", type=Path, default=[ROOT])
  p.add_argument("--repeats", type=int, default=1)
  p.add_argument("--out", type=Path, default=None)
  p.add_argument(
    "--note", default=None, help="The conditions, as free text (e.g. nice, other load)."
  )
  args = p.parse_args(argv)
  rows = []
  with tempfile.TemporaryDirectory(prefix="eval-share-") as work:
    for rep in range(args.repeats):
      for code_root in args.code_roots:
        row = {
          "repeat": rep,
          **measure(code_root.resolve(), args.env, args.algo, args.preset, extra, Path(work)),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
  device = (rows[-1]["device"] or "unknown").replace(" ", "_").lower()
  out = results_path(args.out, f"train_eval_share_{args.env}_{args.algo}_{args.preset}_{device}")
  from c2net_jax import storage

  storage.write_json(
    out,
    {
      "what": "share of a `c2net train` run's wall time spent in training-time evaluations "
      "(eval/walltime over the process's wall time)",
      "command": shlex.join(["python", "benchmarks/train_eval_share.py", *sys.argv[1:]]),
      "device": rows[-1]["device"],
      "cpu_count": os.cpu_count(),
      "env": args.env,
      "algo": args.algo,
      "preset": args.preset,
      "train_args": extra,
      "note": args.note,
      "summary": summary(rows),
      "rows": rows,
    },
  )
  print(f"-> {out}")


if __name__ == "__main__":
  main()
