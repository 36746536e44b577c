"""`c2net discover`: the causal graph of a transitions file (graph.json, graph.dot, graph.png)."""

from __future__ import annotations

from pathlib import Path

import typer

from c2net_jax.cli.common import ActionSquaresOpt, ForceOpt, TestOpt


def register(app: typer.Typer) -> None:
  @app.command("discover")
  def discover_command(
    data: Path = typer.Option(..., "--data", help="Transitions .npz written by `c2net collect`."),
    test: TestOpt = "fisherz",
    alpha: float = typer.Option(0.01, "--alpha", help="Significance level of each CI test."),
    threshold: float = typer.Option(
      0.1, "--threshold", help="Minimum influence score in [0, 1] of a kept edge."
    ),
    conditioning: str = typer.Option(
      "all", "--conditioning", help="all, or backward (PC-style pruning)."
    ),
    action_squares: ActionSquaresOpt = False,
    seed: int = typer.Option(0, "--seed", help="Seed of the rff random features."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: beside --data)."),
    force: ForceOpt = False,
  ) -> None:
    """Discover which inputs (s_t, a_t) drive which outputs (s_t+1, reward components)."""
    from c2net_jax import storage
    from c2net_jax.cli.outputs import check_output_dir
    from c2net_jax.cli.common import check_seed, setup_jax
    from c2net_jax.data import Transitions
    from c2net_jax.discover import DiscoverConfig, discover_graph
    from c2net_jax.report.figures import draw_graph

    check_seed("--seed", seed)
    tests = dict(test=test, alpha=alpha, threshold=threshold, conditioning=conditioning)
    config = DiscoverConfig(**tests, action_squares=action_squares, seed=seed)
    out = Path(out) if out is not None else Path(data).parent
    check_output_dir("--out", out, force, "graph.json")
    setup_jax()
    transitions = Transitions.load(data)
    graph = discover_graph(transitions, config)
    graph.save(out / "graph.json")
    storage.write_text(out / "graph.dot", graph.to_dot())
    draw_graph(graph, out / "graph.png")
    storage.write_json(out / "discover_config.json", {"data": str(data), **vars(config)})
    excluded = {**graph.meta["excluded_inputs"], **graph.meta["excluded_outputs"]}
    print(
      f"{graph.meta['env']}: {graph.num_edges} edges from {len(transitions)} transitions "
      f"({config.test}, alpha={config.alpha:g}, threshold={config.threshold:g}, {graph.meta['seconds']:.1f} s)"
      + (
        f"; excluded {len(excluded)} columns: {', '.join(f'{k} ({v})' for k, v in excluded.items())}"
        if excluded
        else ""
      )
    )
    for name in graph.reward_names:
      parents = sorted(
        (
          (graph.score[graph.input_names.index(p), graph.output_names.index(name)], p)
          for p in graph.parents(name)
        ),
        reverse=True,
      )
      print(f"  {name} <- " + (", ".join(f"{p} ({s:.2f})" for s, p in parents[:8]) or "(none)"))
    print(f"wrote {out / 'graph.json'}, graph.dot, graph.png, discover_config.json")
