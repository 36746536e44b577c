"""Cold time of the pipeline's NCM fit on a pipeline-sized graph, under XLA flag variants.

    python benchmarks/fit_compile.py [--env hopper] [--graph benchmarks/data/hopper_sb3_graph.json]
        [--preset paper] [--variant NAME=FLAGS ...] [--out FILE]

A seed's pipeline fits a fresh NCM over its own graph, so every seed compiles the fit again (the
graph's structure is part of the program): on a GPU that compile is most of the fit stage. Each
variant runs in a process of its own (XLA reads $XLA_FLAGS once, at start), with the persistent
compilation cache off: random-policy transitions of the env (the preset's collection size), the
preset's NCM and ensemble size, and `fit_ncm` as the fit stage calls it. Per variant: the training
program's compile time, its run time, the rest of the fit (W and edge strengths: a Jacobian's
compile and its calls), the whole fit's wall time and the final validation MSE, which a flag that
only changes compile time keeps to float rounding. Default variants: `default` (no flags) and
`autotune0` (`--xla_gpu_autotune_level=0`: GEMM algorithms chosen without timing candidates; a
GPU-only flag). Writes benchmarks/results/fit_compile_<device>.json, rewritten after each variant.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

DEFAULT_VARIANTS = ("default=", "autotune0=--xla_gpu_autotune_level=0")


def fit_once(env_name: str, graph_path: Path, preset: str, epochs: int | None) -> dict:
  """One cold fit in this process: its compile, run and rest times and final validation MSE."""
  import dataclasses

  import jax
  import numpy as np

  import envs
  from _timing import load_edge_list_graph
  from c2net_jax.collect import collect_transitions, random_policy
  from c2net_jax.graph import CausalGraph
  from c2net_jax.ncm import fit_ncm
  from c2net_jax.pipeline import PipelineConfig

  jax.config.update("jax_enable_compilation_cache", False)
  config = PipelineConfig.for_preset(env_name, "ppo", preset)
  ncm = config.ncm if epochs is None else dataclasses.replace(config.ncm, epochs=epochs)
  env = envs.make(env_name)
  data = collect_transitions(env, random_policy(env.action_size), config.collect)
  stored = load_edge_list_graph(graph_path)
  if stored.input_names != env.spec.input_names or stored.output_names != env.spec.output_names:
    raise ValueError(f"--graph {graph_path} is not over {env_name}'s variables")
  graph = CausalGraph.for_spec(env.spec, stored.adjacency, stored.score, stored.pvalue)
  t0 = time.perf_counter()
  fitted = fit_ncm(data, graph, ncm, seeds=config.ncm_seeds)
  wall = time.perf_counter() - t0
  meta = fitted.meta
  return {
    "device": jax.devices()[0].device_kind,
    "edges": int(np.sum(graph.adjacency)),
    "members": config.ncm_seeds,
    "epochs": ncm.epochs,
    "hidden": ncm.hidden,
    "compile_s": meta["compile_s"],
    "train_s": meta["train_s"],
    "rest_s": wall - meta["compile_s"] - meta["train_s"],
    "fit_wall_s": wall,
    "final_val_mse": float(np.mean(fitted.curve["val_mse"][:, -1])),
  }


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--env", default="hopper")
  ap.add_argument("--graph", type=Path, default=ROOT / "benchmarks/data/hopper_sb3_graph.json")
  ap.add_argument("--preset", default="paper", choices=("smoke", "sb3", "paper"))
  ap.add_argument("--epochs", type=int, default=None, help="NCM epochs (default: the preset's)")
  ap.add_argument(
    "--variant",
    nargs="+",
    default=list(DEFAULT_VARIANTS),
    metavar="NAME=FLAGS",
    help="XLA flags added to $XLA_FLAGS for one process each (default: %(default)s)",
  )
  ap.add_argument("--out", type=Path, default=None)
  ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
  args = ap.parse_args()
  if args.epochs is not None and args.epochs < 1:
    ap.exit(2, f"{ap.prog}: error: --epochs must be at least 1, got {args.epochs}\n")
  if not args.graph.is_file():
    ap.exit(2, f"{ap.prog}: error: --graph {args.graph}: no such file\n")
  variants = []
  for item in args.variant:
    name, sep, flags = item.partition("=")
    if not sep or not name:
      ap.exit(2, f"{ap.prog}: error: --variant takes NAME=FLAGS, got {item!r}\n")
    variants.append((name, flags))
  if args.child:
    print(json.dumps(fit_once(args.env, args.graph, args.preset, args.epochs)))
    return
  # This process only names the device and writes the results: it must not take the GPU's memory
  # (JAX's default preallocation) from the fits it starts.
  child_env = dict(os.environ)
  os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
  import jax

  from _timing import device_name, results_path, write_results

  out = results_path(args.out, f"fit_compile_{device_name().replace(' ', '_')}")
  base = child_env.get("XLA_FLAGS", "")
  rows = []
  for name, flags in variants:
    cmd = [sys.executable, __file__, "--child", "--env", args.env, "--graph", str(args.graph)]
    cmd += ["--preset", args.preset]
    cmd += [] if args.epochs is None else ["--epochs", str(args.epochs)]
    env = dict(child_env, XLA_FLAGS=f"{base} {flags}".strip())
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
      sys.stderr.write(proc.stderr)
      rows.append({"variant": name, "flags": flags, "rc": proc.returncode})
    else:
      row = json.loads(proc.stdout.strip().splitlines()[-1])
      rows.append({"variant": name, "flags": flags, "process_s": time.perf_counter() - t0, **row})
    print(json.dumps(rows[-1]), flush=True)
    write_results(
      out,
      rows,
      env=args.env,
      graph=args.graph.name,
      preset=args.preset,
      jax_backend=jax.default_backend(),
    )
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
