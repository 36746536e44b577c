"""All-pairs fisherz discovery on humanoid-sized data: ours (JAX, one solve) vs causal-learn's serial CIT loop.

Data: synthetic linear-Gaussian SCM with humanoid's sizes (261 inputs = 244 states + 17 actions,
250 outputs), 20k samples, correlated inputs and a known sparse graph (3 parents per output).
Every pair j -> i is tested given all other inputs (260 conditioning variables), 65,250 tests.

Ours: compile time (ahead-of-time lower + compile of the two kernels) is reported apart from the
run time (median of repeated runs of the compiled kernels), plus the end-to-end `discover_arrays`
call (validation, degenerate-column checks, kernels, graph assembly). causal-learn: `CIT(data,
"fisherz")` construction (its correlation matrix) is timed once, then a random sample of pairs is
run through its serial loop and the mean per-test time is extrapolated to all pairs (stated in the
output). The accept/reject decisions (p < alpha) and p-values of ours and causal-learn's are compared
on the sampled pairs. Runs on whatever `jax.devices()[0]` is (CPU here, GPU on the lead's H100);
causal-learn always runs on the host CPU.

  python benchmarks/discover_speed.py [--samples 20000] [--pairs 300] [--rff]
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from c2net_jax import storage  # noqa: E402
from c2net_jax import discover as disc  # noqa: E402
from c2net_jax.discover import citests  # noqa: E402


def synthetic_scm(n: int, n_state: int, n_action: int, n_out: int, parents: int, seed: int):
  """Inputs [n, n_state + n_action], outputs [n, n_out] and the true adjacency [inputs, outputs]."""
  rng = np.random.default_rng(seed)
  p = n_state + n_action
  mix = np.eye(n_state)
  for j in range(1, n_state):  # each state correlated with its neighbour, like joint chains
    mix[j - 1, j] = 0.5
  states = rng.normal(size=(n, n_state)) @ mix
  actions = rng.uniform(-1.0, 1.0, size=(n, n_action))
  x = np.concatenate([states, actions], axis=1)
  coef = np.zeros((p, n_out))
  for i in range(n_out):
    src = rng.choice(p, size=parents, replace=False)
    coef[src, i] = rng.uniform(0.3, 1.0, size=parents) * rng.choice([-1.0, 1.0], size=parents)
  y = x @ coef + rng.normal(size=(n, n_out))
  return x, y, coef != 0


def time_ours(x: np.ndarray, y: np.ndarray, repeats: int) -> dict:
  n, p = x.shape
  with jax.enable_x64(True):
    # Data already in memory (on the device for GPUs); on CPU the moments go through NumPy's BLAS.
    on_cpu = jax.default_backend() == "cpu"
    xj, yj = (x, y) if on_cpu else (jax.device_put(jnp.asarray(x)), jax.device_put(jnp.asarray(y)))
    t0 = time.perf_counter()
    moments = citests.moments_blocks if on_cpu else citests._moments_blocks.lower(xj, yj).compile()
    m = moments(xj, yj)
    fisherz = citests.fisherz_all.lower(m["cxx"], m["cxy"], m["cyy"], float(n)).compile()
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
      t0 = time.perf_counter()
      m = moments(xj, yj)
      r, pval, _ = fisherz(m["cxx"], m["cxy"], m["cyy"], float(n))
      jax.block_until_ready(pval)
      runs.append(time.perf_counter() - t0)
    pval = np.asarray(pval)
  return {
    "compile_s": compile_s,
    "run_s": statistics.median(runs),
    "run_s_all": runs,
    "pvalue": pval,
  }


def time_end_to_end(x, y, config, repeats: int):
  names_in = [f"x{j}" for j in range(x.shape[1])]
  names_out = [f"y{i}" for i in range(y.shape[1])]
  runs, graph = [], None
  for _ in range(repeats):
    t0 = time.perf_counter()
    graph = disc.discover_arrays(x, y, names_in, names_out, 244, config)
    runs.append(time.perf_counter() - t0)
  return runs, graph


def _blas_limits(threads):
  """A context limiting BLAS threads (threadpoolctl), or a no-op where it is missing or threads is None."""
  import contextlib

  try:
    from threadpoolctl import threadpool_limits
  except ImportError:
    return contextlib.nullcontext()
  return threadpool_limits(threads) if threads else contextlib.nullcontext()


def time_causallearn(x: np.ndarray, y: np.ndarray, pairs: np.ndarray, probe: int = 10) -> dict:
  """causal-learn's serial loop over `pairs`, in its faster BLAS setting (default threads or 1 thread).

  Small (261 x 261) inverses often run faster single-threaded, especially on a shared CPU, so both
  settings are probed on `probe` tests first and the faster one is timed; both probes are recorded.
  """
  from causallearn.utils.cit import CIT

  p = x.shape[1]
  data = np.concatenate([x, y], axis=1)
  t0 = time.perf_counter()
  cit = CIT(data, "fisherz")
  init_s = time.perf_counter() - t0

  def run(sel):
    return [cit(int(j), p + int(i), [k for k in range(p) if k != j]) for j, i in sel]

  probes = {}
  for threads in (None, 1):
    with _blas_limits(threads):
      cit.pvalue_cache = {
        k: v for k, v in cit.pvalue_cache.items() if ";" not in k
      }  # no cache hits
      t0 = time.perf_counter()
      run(pairs[:probe])
      probes["default" if threads is None else "1"] = (time.perf_counter() - t0) / probe
  best = min(probes, key=probes.get)
  cit.pvalue_cache = {k: v for k, v in cit.pvalue_cache.items() if ";" not in k}
  with _blas_limits(None if best == "default" else 1):
    t0 = time.perf_counter()
    pvals = run(pairs)
    loop_s = time.perf_counter() - t0
  return {
    "init_s": init_s,
    "sampled_loop_s": loop_s,
    "per_test_s": loop_s / len(pairs),
    "pvalue": np.asarray(pvals),
    "blas_threads": best,
    "probe_per_test_s": probes,
  }


def main(argv=None) -> dict:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--samples", type=int, default=20_000)
  ap.add_argument(
    "--pairs", type=int, default=300, help="causal-learn tests timed (then extrapolated)"
  )
  ap.add_argument("--repeats", type=int, default=5)
  ap.add_argument("--alpha", type=float, default=0.01)
  ap.add_argument(
    "--rff", action="store_true", help="also time our rff test end to end (slow on CPU)"
  )
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
  args = ap.parse_args(argv)

  n_state, n_action, n_out = 244, 17, 250
  x, y, true = synthetic_scm(args.samples, n_state, n_action, n_out, parents=3, seed=args.seed)
  p, q = x.shape[1], y.shape[1]
  device = jax.devices()[0]
  print(
    f"device: {device.platform} / {device.device_kind}; jax {jax.__version__}; "
    f"data: {args.samples} x ({p} inputs -> {q} outputs) = {p * q} tests, each given {p - 1} inputs"
  )

  ours = time_ours(x, y, args.repeats)
  if device.platform == "cpu":  # one core against causal-learn's one core: robust to a loaded host
    with _blas_limits(1):
      ours_1 = time_ours(x, y, args.repeats)
  config = disc.DiscoverConfig(test="fisherz", alpha=args.alpha)
  e2e_runs, graph = time_end_to_end(x, y, config, args.repeats)
  metrics = disc.edge_metrics(graph.adjacency, true)

  rng = np.random.default_rng(args.seed + 1)
  flat = rng.choice(p * q, size=min(args.pairs, p * q), replace=False)
  pairs = np.stack([flat // q, flat % q], axis=1)
  cl = time_causallearn(x, y, pairs)
  ours_sampled = ours["pvalue"][pairs[:, 0], pairs[:, 1]]
  same = (ours_sampled < args.alpha) == (cl["pvalue"] < args.alpha)
  cl_total = cl["init_s"] + cl["per_test_s"] * p * q

  result = {
    "benchmark": "discover_speed",
    "test": "fisherz",
    "device_platform": device.platform,
    "device_kind": device.device_kind,
    "jax_version": jax.__version__,
    "host_cpus": os.cpu_count(),
    "host_load_avg_1m_at_end": None,
    "host": platform.processor() or platform.machine(),
    "samples": args.samples,
    "inputs": p,
    "outputs": q,
    "pairs": p * q,
    "conditioning_set_size": p - 1,
    "alpha": args.alpha,
    "ours": {
      "compile_s": ours["compile_s"],
      "run_s": ours["run_s"],
      "run_s_all": ours["run_s_all"],
      "end_to_end_s": statistics.median(e2e_runs),
      "end_to_end_s_all": e2e_runs,
      "edges": graph.num_edges,
      "precision": metrics["precision"],
      "recall": metrics["recall"],
    },
    "causallearn": {
      "init_s": cl["init_s"],
      "sampled_pairs": len(pairs),
      "sampled_loop_s": cl["sampled_loop_s"],
      "per_test_s": cl["per_test_s"],
      "extrapolated_total_s": cl_total,
      "blas_threads": cl["blas_threads"],
      "probe_per_test_s": cl["probe_per_test_s"],
      "extrapolation": f"init_s + per_test_s * {p * q} (mean of {len(pairs)} random pairs)",
    },
    "sampled_decisions_identical": bool(same.all()),
    "sampled_decision_mismatches": int((~same).sum()),
    "sampled_max_abs_pvalue_diff": float(np.max(np.abs(ours_sampled - cl["pvalue"]))),
    "speedup_run": cl_total / ours["run_s"],
    "speedup_end_to_end": cl_total / statistics.median(e2e_runs),
    "speedup_incl_compile": cl_total / (ours["compile_s"] + ours["run_s"]),
  }
  if device.platform == "cpu":
    result["ours_one_thread"] = {
      "run_s": ours_1["run_s"],
      "run_s_all": ours_1["run_s_all"],
      "speedup_run_vs_causallearn_one_thread": cl_total / ours_1["run_s"],
    }
  if args.rff:
    rff_runs, rff_graph = time_end_to_end(
      x, y, disc.DiscoverConfig(test="rff", alpha=args.alpha), 2
    )
    m = disc.edge_metrics(rff_graph.adjacency, true)
    result["ours_rff"] = {
      "first_call_s": rff_runs[0],
      "second_call_s": rff_runs[1],
      "edges": rff_graph.num_edges,
      "precision": m["precision"],
      "recall": m["recall"],
      "untested_pairs": rff_graph.meta["untested_pairs"],
    }

  rows = [
    ("ours fisherz: compile", result["ours"]["compile_s"]),
    ("ours fisherz: run (all pairs)", result["ours"]["run_s"]),
    ("ours fisherz: discover_arrays end to end", result["ours"]["end_to_end_s"]),
    ("causal-learn: CIT init", cl["init_s"]),
    (
      f"causal-learn: {len(pairs)} sampled tests (BLAS threads: {cl['blas_threads']})",
      cl["sampled_loop_s"],
    ),
    (f"causal-learn: all {p * q} tests (extrapolated)", cl_total),
  ]
  if args.rff:
    rows += [
      ("ours rff: first call (incl. compile)", result["ours_rff"]["first_call_s"]),
      ("ours rff: second call", result["ours_rff"]["second_call_s"]),
    ]
  print(f"{'':56s}{'seconds':>12s}")
  for name, s in rows:
    print(f"{name:56s}{s:12.3f}")
  print(
    f"speedup (run): {result['speedup_run']:.0f}x; end to end: {result['speedup_end_to_end']:.0f}x; "
    f"incl. compile: {result['speedup_incl_compile']:.0f}x"
  )
  if "ours_one_thread" in result:
    o1 = result["ours_one_thread"]
    print(
      f"one BLAS thread each: ours {o1['run_s']:.3f} s, speedup (run) {o1['speedup_run_vs_causallearn_one_thread']:.0f}x"
    )
  print(
    f"sampled decisions identical: {result['sampled_decisions_identical']} "
    f"(max |p diff| {result['sampled_max_abs_pvalue_diff']:.2e}); ours vs true graph: "
    f"precision {metrics['precision']:.3f}, recall {metrics['recall']:.3f}, {graph.num_edges} edges"
  )
  result["host_load_avg_1m_at_end"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
  kind = re.sub(r"[^A-Za-z0-9]+", "_", device.device_kind).strip("_").lower() or device.platform
  path = storage.write_json(args.out / f"discover_speed_{device.platform}_{kind}.json", result)
  print(f"wrote {path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path}")
  return result


if __name__ == "__main__":
  main()
