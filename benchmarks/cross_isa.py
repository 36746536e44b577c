"""Committed baselines' reference returns under each x86-64 instruction set and XLA:CPU setting.

XLA:CPU compiles for the host's instruction set (`--xla_cpu_max_isa` caps it), so one program can
round differently on another CPU. For each setting (extra XLA flags, or the process pinned to one
core) and each instruction set, a fresh process measures committed baselines' reference returns: the
rollout `c2net_jax.training.export.check_reference` runs (its recorded episodes, seed and 1000 steps), compile
apart, then the best of `--repeats` runs for env steps/s (every repeat must give the same returns).
`--rounds N` measures every row N times, alternating, and keeps the best round (for throughput on a
shared CPU). The JSON holds every row's returns and, per (baseline, setting), whether every
instruction set gave the same returns bit for bit, the largest spread across them (with and without
the recorded returns) and env steps/s against the default setting at the same instruction set.

  python benchmarks/cross_isa.py [--baselines DIR ...] [--isas default AVX2 AVX SSE4_2]
      [--settings default eigen_1thread ...] [--repeats 3] [--rounds 1] [--merge]
      [--out benchmarks/results/cross_isa_cpu.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# name -> (extra XLA flags, CPU affinity or None). "one_core" leaves XLA's flags alone and pins the
# process to one core, so every thread pool (XLA's and Eigen's) has one thread; it compiles afresh
# (JAX's cache keys on the flags, not the core count).
SETTINGS = {
  "default": ("", None),
  "eigen_1thread": ("--xla_cpu_multi_thread_eigen=false", None),
  "one_core": ("", "0"),
  "no_xnnpack": ("--xla_cpu_use_xnnpack=false", None),
  "strict_dot": ("--xla_cpu_strict_dot_conv_math=true", None),
  "no_platform_math": ("--xla_cpu_enable_platform_dependent_math=false", None),
  "vector_128": ("--xla_cpu_prefer_vector_width=128", None),
  "vector_256": ("--xla_cpu_prefer_vector_width=256", None),
  "no_platform_math_vector_128": (
    "--xla_cpu_enable_platform_dependent_math=false --xla_cpu_prefer_vector_width=128",
    None,
  ),
}
DEFAULT_BASELINES = [
  "experiments/results/baselines/hopper-ppo-sb3",
  "experiments/results/baselines/hopper-sac-sb3",
]


def cpuinfo() -> dict:
  """The first core's model name and x86 vector extensions (`storage.host_cpu`)."""
  from c2net_jax import storage

  cpu = storage.host_cpu()
  return {"model": cpu["model"], "flags": cpu["flags"]}


def child(baseline_dir: str, repeats: int) -> dict:
  """Runs in the measuring process: one baseline's reference rollout, compiled once, run `repeats`
  times (+1 warm-up)."""
  import jax
  import jax.numpy as jnp
  import numpy as np

  from c2net_jax.training import export as baseline
  from c2net_jax.cli.common import setup_jax
  from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout
  from c2net_jax.training.policy import load_policy, run_env

  setup_jax()
  recorded = baseline.read_baseline(baseline_dir)["reference_return"]
  env = run_env(baseline_dir)
  policy_fn, params, spec = load_policy(baseline_dir, None, expect_spec=env.spec)
  config = EvalConfig(
    num_envs=recorded["episodes"], num_steps=None, mode="none", seed=recorded["seed"]
  )
  rollout = make_paired_rollout(env, policy_fn, spec, config)
  args = (
    params,
    jnp.zeros((spec.action_size, spec.num_rewards), jnp.float32),
    None,
    jnp.asarray([0.0], jnp.float32),
    jnp.asarray([1.0], jnp.float32),
    jax.random.PRNGKey(recorded["seed"]),
  )
  t0 = time.perf_counter()
  compiled = rollout.lower(*args).compile()
  compile_s = time.perf_counter() - t0
  runs, returns = [], None
  for _ in range(repeats + 1):
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    runs.append(time.perf_counter() - t0)
    total = np.asarray(out["returns"][0]).sum(-1)
    assert returns is None or total.tolist() == returns, "repeats differ"
    returns = total.tolist()
    steps = float(np.sum(np.asarray(out["length"])))
  best = min(runs[1:])
  return {
    "returns": returns,
    "return_mean": float(np.mean(returns)),
    "compile_s": round(compile_s, 2),
    "run_s": round(best, 4),
    "env_steps": steps,
    "env_steps_per_s": round(steps / best, 1),
  }


def measure(baseline_dir: str, setting: str, isa: str, repeats: int) -> dict:
  """One row: `child` in a fresh process under `setting` and `isa` ("default": the host's own)."""
  flags, affinity = SETTINGS[setting]
  xla = " ".join(f for f in (flags, "" if isa == "default" else f"--xla_cpu_max_isa={isa}") if f)
  env = {**os.environ, "XLA_FLAGS": xla}
  cmd = [sys.executable, __file__, "--child", baseline_dir, "--repeats", str(repeats)]
  if affinity is not None:
    cmd = ["taskset", "-c", affinity, *cmd]
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
  proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
  if proc.returncode:
    return {"error": proc.stderr.strip().splitlines()[-5:], "xla_flags": xla}
  return {"xla_flags": xla, **json.loads(proc.stdout.strip().splitlines()[-1])}


def spread(rows: list[dict]) -> dict:
  """Across rows: whether all returns are equal bit for bit, the largest per-episode spread (max -
  min) absolute and relative, and the spread of the means."""
  import numpy as np

  r = np.array([row["returns"] for row in rows], np.float64)
  means = r.mean(1)
  return {
    "identical": bool((r == r[0]).all()),
    "episodes_differing": int((r != r[0]).any(0).sum()),
    "max_abs": float((r.max(0) - r.min(0)).max()),
    "max_rel": float(((r.max(0) - r.min(0)) / np.abs(r).min(0)).max()),
    "mean_abs": float(means.max() - means.min()),
    "mean_rel": float((means.max() - means.min()) / np.abs(means).min()),
  }


def summarize(rows: list[dict], recorded: dict[str, list[float]]) -> list[dict]:
  """Per (baseline, setting): `spread` across its instruction sets, the same with the recorded
  returns added, and env steps/s relative to the default setting at each instruction set."""
  out = []
  ok = [r for r in rows if "returns" in r]
  for name in dict.fromkeys(r["baseline"] for r in ok):
    for setting in dict.fromkeys(r["setting"] for r in ok if r["baseline"] == name):
      group = [r for r in ok if r["baseline"] == name and r["setting"] == setting]
      ratios = {}
      for r in group:
        base = next(
          (
            d
            for d in ok
            if d["baseline"] == name and d["setting"] == "default" and d["isa"] == r["isa"]
          ),
          None,
        )
        if base is not None:
          ratios[r["isa"]] = round(r["env_steps_per_s"] / base["env_steps_per_s"], 3)
      out.append(
        {
          "baseline": name,
          "setting": setting,
          "isas": [r["isa"] for r in group],
          "across_isas": spread(group),
          "with_recorded": spread(group + [{"returns": recorded[name]}]),
          "reproduces_recorded": [r["isa"] for r in group if r["returns"] == recorded[name]],
          "throughput_vs_default": ratios,
        }
      )
  return out


def main(argv: list[str] | None = None) -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--baselines", nargs="*", default=DEFAULT_BASELINES)
  p.add_argument("--isas", nargs="*", default=["default", "AVX2", "AVX", "SSE4_2"])
  p.add_argument("--settings", nargs="*", default=["default"], choices=sorted(SETTINGS))
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument(
    "--rounds",
    type=int,
    default=1,
    help="measure every row this many times, alternating (env steps/s: the best round)",
  )
  p.add_argument("--out", default="benchmarks/results/cross_isa_cpu.json")
  p.add_argument("--merge", action="store_true", help="keep the rows already in --out")
  p.add_argument("--child", help=argparse.SUPPRESS)
  args = p.parse_args(argv)
  if args.child:
    print(json.dumps(child(args.child, args.repeats)))
    return
  from c2net_jax.training import export as baseline
  from c2net_jax import storage

  out = Path(args.out)
  old = storage.read_json(out) if args.merge and out.is_file() else {}
  rows = old.get("rows", [])
  command = " ".join(["python benchmarks/cross_isa.py", *(sys.argv[1:] if argv is None else argv)])
  commands = [*old.get("commands", []), command]
  # Rows kept from --out name their baseline; a name not given now is a committed one.
  dirs = {r["baseline"]: f"experiments/results/baselines/{r['baseline']}" for r in rows}
  dirs |= {Path(b).name: b for b in args.baselines}
  recorded = {
    name: baseline.read_baseline(ROOT / d)["reference_return"]["returns"]
    for name, d in dirs.items()
  }
  seen = {}  # rows measured by this invocation: later rounds add their env steps/s
  for _, b, setting, isa in itertools.product(
    range(args.rounds), args.baselines, args.settings, args.isas
  ):
    key = (Path(b).name, setting, isa)
    row = dict(zip(("baseline", "setting", "isa"), key)) | measure(b, setting, isa, args.repeats)
    if "returns" in row:
      prev = seen.get(key, {})
      rounds = prev.get("env_steps_per_s_rounds", []) + [row["env_steps_per_s"]]
      row["env_steps_per_s_rounds"], row["env_steps_per_s"] = rounds, max(rounds)
      row["run_s"] = round(row["env_steps"] / max(rounds), 4)
      row["same_returns_every_round"] = prev.get("returns", row["returns"]) == row["returns"] and (
        prev.get("same_returns_every_round", True)
      )
      seen[key] = row
    rows = [r for r in rows if (r["baseline"], r["setting"], r["isa"]) != key]
    rows.append(row)
    if "returns" in row:
      diff = max(abs(x - y) for x, y in zip(row["returns"], recorded[row["baseline"]]))
      print(
        f"{row['baseline']:16s} {setting:16s} {isa:8s} mean {row['return_mean']:.4f}  "
        f"max |diff| vs recorded {diff:.4f}  {row['env_steps_per_s']:8.0f} steps/s  "
        f"(compile {row['compile_s']:.0f} s)",
        flush=True,
      )
    else:
      print(f"{row['baseline']} {setting} {isa}: failed: {row['error']}", flush=True)
    storage.write_json(
      out,
      {
        "what": "committed baselines' reference returns (the rollout check_reference runs) under"
        " each XLA:CPU setting and instruction set (--xla_cpu_max_isa; default: the host's)",
        "commands": commands,
        "cpu": cpuinfo(),
        "cpu_count": os.cpu_count(),
        "packages": storage.package_versions(),
        "summary": summarize(rows, recorded),
        "rows": rows,
      },
    )


if __name__ == "__main__":
  main()
