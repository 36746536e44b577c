"""Sanity figures for discovery on the real envs: collect transitions with a policy, discover the graph.

For each env: 20k transitions (random policy by default, or a `c2net train` run via --policy
ENV=RUN_DIR), then one graph per CI test. Writes, under experiments/results/graphs/<env>/:
graph.json / graph.dot / graph.png (the first test), graph_<test>.json / .png (any further test),
and summary.md with the strongest parents of every reward component and of each actuated joint's
next velocity, plus the plausibility checks below (computed, not assumed):

* the forward reward's parents include the torso's forward velocity (hopper/walker2d: torso_x_vel,
  humanoid: torso_vx);
* each action `<joint>_torque` drives `next_<joint>_vel`.

  python experiments/discover_envs.py [--envs hopper walker2d humanoid] [--tests fisherz rff]
      [--policy hopper=runs/hopper_ppo] [--transitions 20000] [--cache DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs  # noqa: E402
from c2net_jax import storage  # noqa: E402
from c2net_jax.cli.common import setup_jax  # noqa: E402
from c2net_jax.collect import CollectConfig, collect_transitions, random_policy  # noqa: E402
from c2net_jax.data import Transitions  # noqa: E402
from c2net_jax.discover import DiscoverConfig, discover_graph  # noqa: E402
from c2net_jax.report.figures import draw_graph  # noqa: E402
from c2net_jax.report.markdown import table  # noqa: E402
from c2net_jax.graph import CausalGraph  # noqa: E402

FORWARD_VELOCITY = {"hopper": "torso_x_vel", "walker2d": "torso_x_vel", "humanoid": "torso_vx"}


def make_policy(env, run_dir: str | None):
  """(policy, description): the random policy, or the deterministic policy of a `c2net train` run."""
  if run_dir is None:
    return random_policy(env.action_size), "random uniform"
  from c2net_jax.training.policy import load_policy

  policy_fn, params, _ = load_policy(run_dir, expect_spec=env.spec)
  return (lambda obs, key: policy_fn(params, obs, key)), f"trained ({Path(run_dir).name})"


def checks(graph: CausalGraph, env_name: str) -> list[tuple[str, bool, str]]:
  """(check, passed, detail) for the plausibility checks in the module docstring."""
  out = []
  vel = FORWARD_VELOCITY.get(env_name)
  if vel in graph.input_names and "forward" in graph.output_names:
    parents = _ranked_parents(graph, "forward")
    names = [p for p, _, _ in parents]
    rank = names.index(vel) + 1 if vel in names else None
    j, i = graph.input_names.index(vel), graph.output_names.index("forward")
    out.append(
      (
        f"forward <- {vel}",
        rank is not None,
        f"rank {rank} of {len(names)} parents"
        if rank
        else f"not kept: p = {graph.pvalue[j, i]:.2g}, score = {graph.score[j, i]:.3f} ({len(names)} parents)",
      )
    )
  hits = []
  for a in graph.action_names:
    target = f"next_{a.removesuffix('_torque')}_vel"
    if target in graph.output_names:
      hits.append((a, target, target in graph.children(a)))
  if hits:
    ok = sum(h[2] for h in hits)
    missing = [f"{a} -> {t}" for a, t, h in hits if not h]
    out.append(
      (
        "<joint>_torque -> next_<joint>_vel",
        ok == len(hits),
        f"{ok}/{len(hits)} found" + (f"; missing: {', '.join(missing)}" if missing else ""),
      )
    )
  return out


def _ranked_parents(graph: CausalGraph, output: str) -> list[tuple[str, float, float]]:
  i = graph.output_names.index(output)
  rows = [
    (graph.input_names[j], float(graph.score[j, i]), float(graph.pvalue[j, i]))
    for j in np.flatnonzero(graph.adjacency[:, i])
  ]
  return sorted(rows, key=lambda r: -r[1])


def summary_markdown(
  env_name: str, graphs: dict[str, CausalGraph], policy_desc: str, n: int, top: int = 8
) -> str:
  lines = [
    f"# Discovered causal graph: {env_name}",
    "",
    f"{n} transitions, policy: {policy_desc}. Score in [0, 1] (fisherz: |partial correlation|; "
    "rff: normalised partial cross-covariance); edges need p < alpha and score > threshold.",
    "",
  ]
  for test, g in graphs.items():
    m = g.meta
    lines += [
      f"## {test} (alpha={m['alpha']}, threshold={m['threshold']}): {g.num_edges} edges, {m['seconds']:.1f} s",
      "",
    ]
    excl = {**m["excluded_inputs"], **m["excluded_outputs"]}
    if excl:
      lines += ["Excluded columns: " + ", ".join(f"`{k}` ({v})" for k, v in excl.items()), ""]
    if m.get("deterministic_outputs"):
      lines += [
        "Deterministic (exactly linear) outputs: "
        + ", ".join(f"`{k}`" for k in m["deterministic_outputs"]),
        "",
      ]
    cells = []
    outputs = list(g.reward_names) + [
      f"next_{a.removesuffix('_torque')}_vel"
      for a in g.action_names
      if f"next_{a.removesuffix('_torque')}_vel" in g.output_names
    ]
    for out in outputs:
      parents = _ranked_parents(g, out)
      cell = ", ".join(f"{p} ({s:.2f})" for p, s, _ in parents[:top]) or "(none)"
      more = f" ... +{len(parents) - top}" if len(parents) > top else ""
      cells.append((out, f"{cell}{more}"))
    lines += table("output | top parents (score)", cells)
    found = [(name, "pass" if ok else "FAIL", detail) for name, ok, detail in checks(g, env_name)]
    lines += ["", *table("check | result | detail", found)]
    lines.append("")
  return "\n".join(lines)


def run_env(
  env_name: str,
  tests: list[str],
  policy_dir: str | None,
  transitions: int,
  alpha: float,
  threshold: float,
  out_root: Path,
  seed: int,
  cache: Path | None = None,
) -> dict:
  env = envs.make(env_name)
  policy, policy_desc = make_policy(env, policy_dir)
  cached = (
    cache
    / f"{env_name}_{transitions}_{seed}_{Path(policy_dir).name if policy_dir else 'random'}.npz"
    if cache
    else None
  )
  t0 = time.perf_counter()
  if cached is not None and cached.exists():
    data = Transitions.load(cached)
    print(f"{env_name}: loaded {len(data)} transitions from {cached}", flush=True)
  else:
    data = collect_transitions(
      env,
      policy,
      CollectConfig(num_transitions=transitions, num_envs=64, seed=seed),
      meta={"policy": policy_desc},
    )
    print(
      f"{env_name}: collected {len(data)} transitions in {time.perf_counter() - t0:.0f} s "
      f"(compile {data.meta['compile_s']:.0f} s), policy {policy_desc}",
      flush=True,
    )
    if cached is not None:
      data.save(cached)
  collect_s = time.perf_counter() - t0
  out = out_root / env_name
  graphs = {}
  for k, test in enumerate(tests):
    graph = discover_graph(
      data, DiscoverConfig(test=test, alpha=alpha, threshold=threshold, seed=seed)
    )
    graphs[test] = graph
    stem = "graph" if k == 0 else f"graph_{test}"
    graph.save(out / f"{stem}.json")
    storage.write_text(out / f"{stem}.dot", graph.to_dot())
    draw_graph(
      graph,
      out / f"{stem}.png",
      title=f"{env_name} ({policy_desc} policy): {test}, {graph.num_edges} edges",
    )
    print(f"  {test}: {graph.num_edges} edges in {graph.meta['seconds']:.1f} s", flush=True)
    for name, ok, detail in checks(graph, env_name):
      print(f"    {'pass' if ok else 'FAIL'}  {name}: {detail}")
  storage.write_text(out / "summary.md", summary_markdown(env_name, graphs, policy_desc, len(data)))
  return {
    "env": env_name,
    "collect_s": collect_s,
    "edges": {t: g.num_edges for t, g in graphs.items()},
  }


def main(argv=None) -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "humanoid"])
  ap.add_argument("--tests", nargs="+", default=["fisherz", "rff"], choices=["fisherz", "rff"])
  ap.add_argument(
    "--policy",
    action="append",
    default=[],
    metavar="ENV=RUN_DIR",
    help="use a trained policy for ENV (repeatable); default: random policy",
  )
  ap.add_argument("--transitions", type=int, default=20_000)
  ap.add_argument("--alpha", type=float, default=0.01)
  ap.add_argument("--threshold", type=float, default=0.1)
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument(
    "--out", type=Path, default=Path(__file__).resolve().parent / "results" / "graphs"
  )
  ap.add_argument(
    "--cache",
    type=Path,
    default=None,
    help="keep collected transitions here (outside the repo) and reuse them on reruns",
  )
  args = ap.parse_args(argv)
  policies = dict(p.split("=", 1) for p in args.policy)
  unknown = sorted(set(policies) - set(args.envs))
  if unknown:
    raise SystemExit(f"--policy given for envs not in --envs: {unknown}")
  setup_jax()
  for env_name in args.envs:
    run_env(
      env_name,
      args.tests,
      policies.get(env_name),
      args.transitions,
      args.alpha,
      args.threshold,
      args.out,
      args.seed,
      args.cache,
    )


if __name__ == "__main__":
  main()
