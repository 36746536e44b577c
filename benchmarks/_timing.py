"""Shared helpers for the benchmark scripts: compile apart from run, best of N, device name, results
JSON, XLA's cost analysis, and the stored edge-list graphs under benchmarks/data/.

`compile_all` can compile several jitted functions at once from a thread pool: XLA compiles in C++
without the GIL, so on a many-core host (the GPU machines have 16 cores) a batch of MJX programs
compiles in about the time of the slowest one. Compile times measured that way are wall times under
that concurrency (an upper bound for each); the timed runs themselves always run one at a time.
"""

from __future__ import annotations

import concurrent.futures
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax


def device_name() -> str:
  """The first device's kind, e.g. 'NVIDIA H100 80GB HBM3' or 'cpu'."""
  return jax.devices()[0].device_kind


RESULTS = Path(__file__).resolve().parent / "results"


def results_path(given: Any, name: str) -> Path:
  """The benchmark's results file: `given` (its --out) when set, else RESULTS/<name>.json."""
  return Path(given or RESULTS / f"{name}.json")


def compile_one(fn: Callable[..., Any], args: Sequence[Any]) -> tuple[Any, float]:
  """(compiled, seconds) for `jax.jit`-wrapped `fn` lowered at `args`."""
  t0 = time.perf_counter()
  compiled = fn.lower(*args).compile()
  return compiled, time.perf_counter() - t0


def compile_all(
  jobs: Sequence[tuple[Callable[..., Any], Sequence[Any]]], parallel: int = 1
) -> list[tuple[Any, float]]:
  """`compile_one` for every (fn, args) job, `parallel` at a time; results in job order."""
  if parallel <= 1 or len(jobs) <= 1:
    return [compile_one(fn, args) for fn, args in jobs]
  with concurrent.futures.ThreadPoolExecutor(max_workers=parallel) as pool:
    return list(pool.map(lambda job: compile_one(*job), jobs))


def best_of(
  compiled: Callable[..., Any], make_args: Callable[[int], Sequence[Any]], repeats: int
) -> tuple[float, Any]:
  """Warm-up call on make_args(0), then the best wall time of `repeats` calls on make_args(1..)."""
  first = jax.block_until_ready(compiled(*make_args(0)))
  best = float("inf")
  for r in range(repeats):
    args = make_args(r + 1)
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    best = min(best, time.perf_counter() - t0)
  return best, first


def xla_cost(lowered_or_compiled: Any) -> dict[str, float]:
  """XLA's cost analysis (flops, bytes accessed, ...) of a lowered or compiled jitted function, as one
  dict (some JAX versions return a list with one dict per device program); {} where the backend gives
  none (JAX 0.11 on GPU returns None for a lowered, not yet compiled, function)."""
  cost = lowered_or_compiled.cost_analysis()
  cost = cost[0] if isinstance(cost, (list, tuple)) and cost else cost
  return dict(cost) if cost else {}


def write_results(out: Any, rows: list[dict], **meta: Any) -> None:
  """Writes {device, jax, packages, matmul_precision, xla_flags, **meta, rows} as JSON, atomically
  (`storage.write_json`): callers rewrite it after every row, so a killed run keeps what finished
  and never a torn file. `xla_flags` is $XLA_FLAGS (empty when unset), since flags change timings."""
  import os
  from c2net_jax import storage

  record = {
    "device": device_name(),
    "jax": jax.__version__,
    "packages": storage.package_versions(),
    "matmul_precision": os.environ.get("JAX_DEFAULT_MATMUL_PRECISION", "default"),
    "xla_flags": os.environ.get("XLA_FLAGS", ""),
    **meta,
    "rows": rows,
  }
  storage.write_json(out, record)


def add_aggregation_argument(parser) -> None:
  """The benchmarks' `--aggregation` option: how the GNN sums its messages (`GNN.aggregation`)."""
  parser.add_argument(
    "--aggregation",
    choices=("auto", "segment", "dense"),
    default="auto",
    help="GNN message sums (GNN.aggregation; auto: dense off-CPU, segment on CPU).",
  )


def add_parallel_compile_argument(parser) -> None:
  """The benchmarks' `--parallel-compile` option: how many programs `compile_all` compiles at once."""
  parser.add_argument(
    "--parallel-compile", type=int, default=1, help="compile this many programs at once (threads)"
  )


def print_table(rows: list[dict], columns: str | Sequence[tuple[str, str, str]]) -> None:
  """A markdown table of `rows`; columns are (header, row key, format spec), e.g. ("env steps/s", "sps", ",.0f"),
  or one string of `header=key[:spec]` items separated by "; " ("envs=num_envs; env steps/s=sps:,.0f").
  A row without the key shows an empty cell."""
  if isinstance(columns, str):
    columns = [
      (h, *(k.split(":", 1) + [""])[:2]) for h, k in (c.split("=", 1) for c in columns.split("; "))
    ]
  from c2net_jax.report.markdown import table

  cells = [[format(r[k], f) if k in r else "" for _, k, f in columns] for r in rows]
  print("\n" + "\n".join(table([h for h, _, _ in columns], cells)))


def load_edge_list_graph(path: Any):
  """A `CausalGraph` from an edge-list JSON ({input_names, output_names, n_state, edges: [[i, o], ...]},
  as in benchmarks/data/), every edge kept."""
  import json
  from pathlib import Path

  import numpy as np

  from c2net_jax.graph import CausalGraph

  path = Path(path)
  d = json.loads(path.read_text())
  adj = np.zeros((len(d["input_names"]), len(d["output_names"])), bool)
  for i, o in d["edges"]:
    adj[i, o] = True
  return CausalGraph(
    tuple(d["input_names"]),
    tuple(d["output_names"]),
    int(d["n_state"]),
    adj,
    adj.astype(np.float32),
    np.where(adj, 0.0, 1.0),
    {"source": path.name},
  )


def fresh_head(n_state: int, n_action: int, n_reward: int, width: int):
  """A `WeightHead` (two layers of `width`) with freshly initialised params and unit scales: for speed."""
  import jax.numpy as jnp
  import numpy as np

  from c2net_jax.ncm.head import MLP, HeadConfig, WeightHead

  config = HeadConfig(hidden=(width, width))
  params = MLP(config.hidden, n_action * n_reward).init(
    jax.random.PRNGKey(0), jnp.zeros((1, n_state))
  )["params"]
  zeros, ones = (
    np.zeros((n_action, n_reward), np.float32),
    np.ones((n_action, n_reward), np.float32),
  )
  return WeightHead(
    config, params, np.zeros(n_state, np.float32), np.ones(n_state, np.float32), zeros, ones
  )


def fresh_ncm(graph: Any, config: Any, seeds: int = 1):
  """A `FittedNCM` with freshly initialised params (members `member_keys(0, i)`) and a unit normaliser
  over `graph`: what a speed benchmark needs, since cost does not depend on the values."""
  import jax.numpy as jnp
  import numpy as np

  from c2net_jax.ncm import FittedNCM, Normalizer, build_model, member_keys

  n_in, n_out = len(graph.input_names), len(graph.output_names) - graph.n_state
  model = build_model(graph, config)
  params = jax.vmap(lambda k: model.init(k, jnp.zeros((1, n_in)))["params"])(member_keys(0, seeds))
  unit = Normalizer(
    np.zeros(n_in, np.float32),
    np.ones(n_in, np.float32),
    np.zeros(n_out, np.float32),
    np.ones(n_out, np.float32),
  )
  return FittedNCM(
    config,
    graph,
    params,
    unit,
    {},
    np.full((graph.n_action, n_out), 0.1, np.float32),
    graph.adjacency.astype(np.float32),
  )
