"""What `--action-squares` changes in discovery, on the transitions of finished pipeline runs.

    python experiments/action_squares.py RUN [RUN ...] [--out DIR]

Each run's transitions are discovered again with its own discover settings, once as the run did
and once with each action's squared deviation from its mean tested as well (`--action-squares`,
Fisher-z only). A quadratic control cost depends on an action symmetrically, which a linear test
misses where the policy's actions centre on zero. Per run and variant: the direct action -> reward
edges of every reward component, the graph's edge count, and whether the NCM (at the run's horizon)
has any path from an action to a reward; a run without one stops before its fit. Writes
DIR/action_squares.json and DIR/README.md (DIR: experiments/results/discovery/action_squares).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from c2net_jax import storage  # noqa: E402
from c2net_jax.data import Transitions  # noqa: E402
from c2net_jax.discover import discover_graph  # noqa: E402
from c2net_jax.graph import CausalGraph  # noqa: E402
from c2net_jax.ncm.topology import NoActionRewardPath, build_topology  # noqa: E402
from c2net_jax.pipeline.config import PipelineConfig  # noqa: E402
from c2net_jax.report.markdown import table  # noqa: E402
from c2net_jax.run_dir import RunDir  # noqa: E402

OUT = Path("experiments/results/discovery/action_squares")


def graph_figures(graph: CausalGraph, horizon: int) -> dict:
  """Direct action -> reward edges per reward, the edge count, and whether the NCM has a path."""
  actions = set(graph.action_names)
  direct = {r: sorted(p for p in graph.parents(r) if p in actions) for r in graph.reward_names}
  try:
    build_topology(graph, horizon)
    path = True
  except NoActionRewardPath:
    path = False
  return {"edges": graph.num_edges, "action_reward_edges": direct, "path": path}


def compare_run(run: Path) -> dict:
  """The run's graph (as it discovered it) against its transitions discovered with action squares."""
  rd = RunDir(run)
  config = PipelineConfig.from_dict(rd.summary()["config"])
  settings = config.discover
  if settings.test != "fisherz" or settings.action_squares:
    raise ValueError(
      f"{run}: discovered with {settings.test}, action squares {settings.action_squares}: "
      "nothing to compare (fisherz without squares)"
    )
  horizon = config.ncm.horizon
  data = Transitions.load(rd.transitions())
  t0 = time.perf_counter()
  squares = discover_graph(data, dataclasses.replace(settings, action_squares=True))
  seconds = time.perf_counter() - t0
  return {
    "run": str(run),
    "env": config.env,
    "seed": config.seed,
    "transitions": len(data),
    "horizon": horizon,
    "plain": graph_figures(CausalGraph.load(rd.graph()), horizon),
    "squares": {**graph_figures(squares, horizon), "discover_s": round(seconds, 1)},
  }


def markdown(rows: list[dict], command: str) -> str:
  rewards = list(rows[0]["plain"]["action_reward_edges"])
  head = [
    "run",
    "seed",
    "variant",
    "edges",
    *[f"actions -> {w}" for w in rewards],
    "path to a reward",
  ]
  cells = []
  for r in rows:
    for variant in ("plain", "squares"):
      g = r[variant]
      cells.append(
        (
          Path(r["run"]).name,
          r["seed"],
          variant,
          g["edges"],
          *[len(g["action_reward_edges"][w]) for w in rewards],
          "yes" if g["path"] else "no",
        )
      )
  lines = [
    "# What `--action-squares` changes in discovery",
    "",
    f"Reproduce: `{command}`",
    "",
    "Each run's transitions discovered with its own Fisher-z settings, as the run did (plain) and "
    "with each action's squared deviation from its mean tested as well (squares). The action "
    "columns count the actions with a direct edge into that reward component; a run with no path "
    "from an action to a reward (at its NCM horizon) stops before its fit.",
    "",
    *table(head, cells),
  ]
  return "\n".join(lines) + "\n"


def main(argv=None) -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("runs", nargs="+", type=Path, help="finished pipeline run directories")
  ap.add_argument("--out", type=Path, default=OUT)
  args = ap.parse_args(argv)
  from c2net_jax.cli.common import setup_jax

  setup_jax()
  try:
    rows = [compare_run(run) for run in args.runs]
  except (ValueError, FileNotFoundError, KeyError) as e:
    print(f"action_squares.py: error: {e}", file=sys.stderr)
    sys.exit(2)
  command = "python experiments/action_squares.py " + " ".join(str(r) for r in args.runs)
  if args.out != OUT:
    command += f" --out {args.out}"
  storage.write_json(args.out / "action_squares.json", {"command": command, "rows": rows})
  storage.write_text(args.out / "README.md", markdown(rows, command))
  for r in rows:
    p, s = r["plain"], r["squares"]
    print(f"{r['run']}: edges {p['edges']} -> {s['edges']}, path {p['path']} -> {s['path']}")


if __name__ == "__main__":
  main()
