"""NCM speed: training time of 1 vs K vmapped seeds (compile time separate) and the per-call cost of
state-dependent causal weights W(s) for a batch of states.

    python benchmarks/ncm_speed.py [--model gnn] [--hidden 128] [--epochs N] [--repeats N] [--seeds 1,8] [--states 4096]

Data: 20k causal_chain transitions (random policy) through the env's true graph, so the benchmark
needs no discovery and runs the same on CPU and GPU. Target: 8 vmapped seeds in <= 2x the time of
one (this holds where the device is not saturated by one member, i.e. on a GPU; on a small CPU the
members share the same cores). Training time is the best of `--repeats` calls after a warm-up (default
1 on CPU, 5 elsewhere) of `--epochs` epochs (default 3 on CPU, 10 elsewhere, so that one GPU call lasts
well over its fixed costs). Each seed count also reports XLA's cost analysis of one optimizer step
(`make_step_fn`, vmapped): FLOPs, which do not depend on the load, and bytes accessed, as the
compiler of the device counts them. Writes benchmarks/results/ncm_speed_<device>.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from c2net_jax.cli.common import config_from, setup_jax  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import envs  # noqa: E402
from c2net_jax import storage  # noqa: E402
from c2net_jax.collect import CollectConfig, collect_transitions, random_policy  # noqa: E402
from c2net_jax.graph import CausalGraph  # noqa: E402
from c2net_jax.ncm import (
  NCMConfig,
  Normalizer,
  build_model,
  make_step_fn,
  make_train_fn,  # noqa: E402
  make_weight_vector_fn,
  make_weights_fn,
  member_keys,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import add_aggregation_argument, best_of, compile_one, xla_cost  # noqa: E402


def per_state_timing(fn, args: tuple, reps: int = 5) -> dict[str, float]:
  """Compile time of jitted `fn` at `args` (whose second is the batch of states) and its mean time
  per call over `reps` calls after a warm-up (also the first-call transfer)."""
  compiled, compile_s = compile_one(fn, args)
  jax.block_until_ready(compiled(*args))
  t0 = time.perf_counter()
  for _ in range(reps):
    jax.block_until_ready(compiled(*args))
  call_s = (time.perf_counter() - t0) / reps
  states = int(args[1].shape[0])
  return {
    "states": states,
    "compile_s": compile_s,
    "call_s": call_s,
    "us_per_state": 1e6 * call_s / states,
    "ensemble_members": 1,
  }


def step_cost(model, cfg: NCMConfig, seeds: int, x: jax.Array, y: jax.Array) -> dict[str, float]:
  """XLA's cost analysis of one optimizer step of `seeds` vmapped members (one minibatch)."""
  init, step = make_step_fn(model, cfg)
  lam, lr = jnp.full(seeds, cfg.lambda_sparse), jnp.full(seeds, cfg.lr)
  params, opt_state = jax.vmap(init, in_axes=(0, None, 0))(member_keys(0, seeds), x[:1], lr)
  fn = jax.jit(jax.vmap(step, in_axes=(0, 0, 0, 0, None, None)))
  cost = xla_cost(
    fn.lower(params, opt_state, lam, lr, x[: cfg.batch_size], y[: cfg.batch_size]).compile()
  )
  return {
    "step_gflops": float(cost.get("flops", float("nan"))) / 1e9,
    "step_mb_accessed": float(cost.get("bytes accessed", float("nan"))) / 1e6,
  }


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--model", default="gnn")
  ap.add_argument("--hidden", type=int, default=128)
  ap.add_argument(
    "--epochs", type=int, default=None, help="Training epochs (default: 3 on CPU, 10 elsewhere)."
  )
  ap.add_argument(
    "--repeats",
    type=int,
    default=None,
    help="Timed training calls, best counts (default: 1 on CPU, 5 elsewhere).",
  )
  ap.add_argument("--batch-size", type=int, default=256)
  ap.add_argument("--seeds", default="1,8")
  ap.add_argument("--states", type=int, default=4096)
  ap.add_argument("--state-conditioned", action="store_true")
  add_aggregation_argument(ap)
  ap.add_argument(
    "--matmul-precision",
    choices=("default", "high", "highest"),
    default=None,
    help="jax_default_matmul_precision for the whole run (default: $JAX_DEFAULT_MATMUL_PRECISION, else "
    "JAX's default: TF32 tensor cores for float32 on recent NVIDIA GPUs; no effect on CPUs).",
  )
  ap.add_argument(
    "--train-dtype",
    choices=("float32", "bfloat16"),
    default="float32",
    help="NCMConfig.train_dtype: the GNN's activations while training (bfloat16: mixed precision).",
  )
  ap.add_argument(
    "--no-cache",
    action="store_true",
    help="Disable the persistent compilation cache (honest compile times).",
  )
  ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
  args = ap.parse_args()
  if not args.no_cache:
    setup_jax()
  if args.matmul_precision:
    jax.config.update("jax_default_matmul_precision", args.matmul_precision)
  precision = args.matmul_precision or os.environ.get("JAX_DEFAULT_MATMUL_PRECISION", "default")
  on_cpu = jax.devices()[0].platform == "cpu"
  args.epochs = args.epochs or (3 if on_cpu else 10)
  args.repeats = args.repeats or (1 if on_cpu else 5)
  env = envs.make("causal_chain")
  data = collect_transitions(
    env, random_policy(env.action_size), CollectConfig(num_transitions=20_000, num_envs=64)
  )
  adj = env.true_adjacency()
  graph = CausalGraph.for_spec(env.spec, adj, adj.astype(np.float32), np.where(adj, 0.0, 1.0))
  cfg = config_from(NCMConfig, vars(args))  # the flags named after NCMConfig's fields
  model = build_model(graph, cfg)
  if args.model == "gnn":
    model = model.clone(aggregation=args.aggregation)
  nz = Normalizer.fit(data)
  x, y = jnp.asarray(nz.x(data)), jnp.asarray(nz.y(data))
  xv, yv = x[:2048], y[:2048]
  train = jax.jit(
    jax.vmap(make_train_fn(model, cfg, len(data)), in_axes=(0, 0, 0, None, None, None, None))
  )
  steps = cfg.epochs * (len(data) // cfg.batch_size)
  results = {
    "model": args.model,
    "hidden": args.hidden,
    "epochs": args.epochs,
    "repeats": args.repeats,
    "batch_size": args.batch_size,
    "optimizer_steps": steps,
    "train_dtype": args.train_dtype,
    "n_train": len(data),
    "state_conditioned": args.state_conditioned,
    "aggregation": args.aggregation if args.model == "gnn" else None,
    "device_kind": jax.devices()[0].device_kind,
    "platform": jax.devices()[0].platform,
    "jax": jax.__version__,
    "packages": storage.package_versions(),
    "matmul_precision": precision,
    "persistent_cache": not args.no_cache,
    "training": {},
  }
  params = None
  for s in (int(v) for v in args.seeds.split(",")):
    call = (member_keys(0, s), jnp.full(s, cfg.lambda_sparse), jnp.full(s, cfg.lr), x, y, xv, yv)
    compiled, compile_s = compile_one(train, call)
    run_s, out = best_of(compiled, lambda r: call, args.repeats)
    cost = step_cost(model, cfg, s, x, y)
    results["training"][str(s)] = {
      "compile_s": compile_s,
      "train_s": run_s,
      "ms_per_step": 1e3 * run_s / steps,
      **cost,
    }
    print(
      f"seeds={s}: compile {compile_s:.2f}s, train {run_s:.3f}s ({1e3 * run_s / steps:.3f} ms/step); one step: "
      f"{cost['step_gflops']:.3f} GFLOP, {cost['step_mb_accessed']:.1f} MB accessed",
      flush=True,
    )
    if params is None:
      params = out[0]
  t = results["training"]
  ks = sorted(t, key=int)
  if len(ks) > 1:
    results["ratio_train_s"] = t[ks[-1]]["train_s"] / t[ks[0]]["train_s"]
    results["target_met"] = results["ratio_train_s"] <= 2.0
  obs = jnp.asarray(data.obs[: args.states])
  wfn = jax.jit(jax.vmap(make_weights_fn(model, nz, graph.n_state), in_axes=(None, 0)))
  results["state_weights"] = per_state_timing(wfn, (params, obs))
  w_s = results["state_weights"]["call_s"]
  print(
    f"W(s) for {obs.shape[0]} states: {1e3 * w_s:.2f} ms per call ({1e6 * w_s / obs.shape[0]:.2f} us/state)"
  )
  # What the state-mode rollout evaluates each step: c(s) = W(s) @ mix in one VJP.
  mix = jnp.ones(len(graph.reward_names))
  vfn = jax.jit(jax.vmap(make_weight_vector_fn(model, nz, graph.n_state), in_axes=(None, 0, None)))
  vector = per_state_timing(vfn, (params, obs, mix))
  v_s = vector["call_s"]
  results["state_weight_vector"] = {**vector, "speedup_vs_full_W": w_s / v_s}
  print(
    f"W(s) @ mix (one VJP) for {obs.shape[0]} states: {1e3 * v_s:.2f} ms per call ({w_s / v_s:.1f}x faster than full W)"
  )
  kind = results["device_kind"].replace(" ", "_").lower()
  suffix = ("" if precision == "default" else f"_{precision}") + (
    "" if args.train_dtype == "float32" else f"_{args.train_dtype}"
  )
  path = storage.write_json(args.out / f"ncm_speed_{kind}{suffix}.json", results)
  print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")


if __name__ == "__main__":
  main()
