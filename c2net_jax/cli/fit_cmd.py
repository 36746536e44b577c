"""`c2net fit`: fit the neural causal model(s) on a dataset through a discovered graph."""

from __future__ import annotations

from pathlib import Path

import typer

from c2net_jax.cli.common import ForceOpt


def _check_fits(dataset, data: Path, graph, graph_path: Path) -> None:
  """ValueError naming both files when the graph's variables are not the dataset's, or when it was
  discovered on another env than the dataset's (`identity.check`)."""
  from c2net_jax import identity

  spec = dataset.spec
  if tuple(graph.input_names) == tuple(spec.input_names) and tuple(graph.output_names) == tuple(
    spec.output_names
  ):
    identity.check(f"--graph {graph_path}", graph.identity, f"--data {data}", dataset.identity)
    return
  have = f"{spec.obs_size} states, {spec.action_size} actions, {spec.num_rewards} rewards"
  want = f"{graph.n_state} states, {graph.n_action} actions, {graph.n_reward} rewards"
  env = graph.meta.get("env") if isinstance(graph.meta, dict) else None
  detail = f"{have} vs {want}" if have != want else "same sizes, other variable names"
  raise ValueError(
    f"--data {data} ({spec.name}) does not fit --graph {graph_path}"
    + (f" ({env})" if env else "")
    + f": {detail}"
  )


# What `c2net fit` writes beside each model's ncm.npz (the model itself is written last).
MODEL_FILES = ("weights.json", "curve.json")


def check_fit_model(flag: str, path: str | Path) -> None:
  """ValueError, before any work, for a `c2net fit` model directory that lacks one of the files fit
  writes beside the model (a fit killed mid-write, or a file removed); a model the pipeline wrote
  (ncm.npz alone) passes."""
  path = Path(path)
  found = [name for name in MODEL_FILES if (path / name).is_file()]
  if found and len(found) < len(MODEL_FILES):
    missing = next(name for name in MODEL_FILES if name not in found)
    raise ValueError(
      f"{flag} {path}: an incomplete c2net fit model (no {missing} beside {found[0]}); fit it "
      "again with `c2net fit --force`"
    )


def register(app: typer.Typer) -> None:
  @app.command("fit")
  def fit_command(
    data: Path = typer.Option(..., "--data", help="Transitions .npz written by `c2net collect`."),
    graph: Path = typer.Option(
      ..., "--graph", help="Causal graph JSON written by `c2net discover`."
    ),
    model: str = typer.Option("gnn", "--model", help="gnn | attention | mlp | all"),
    seeds: int = typer.Option(1, "--seeds", help="Ensemble members, trained together (vmapped)."),
    out: Path = typer.Option(Path("runs/fit"), "--out", help="Output directory."),
    force: ForceOpt = False,
    hidden: int = typer.Option(128, "--hidden"),
    layers: int = typer.Option(3, "--layers"),
    horizon: int = typer.Option(
      1, "--horizon", help="Time steps the graph is unrolled over (gnn)."
    ),
    epochs: int = typer.Option(30, "--epochs"),
    batch_size: int = typer.Option(
      256,
      "--batch-size",
      help="Minibatch rows; more than the training rows is one batch of them all (said on stderr).",
    ),
    lr: float = typer.Option(1e-3, "--lr"),
    lambda_sparse: float = typer.Option(1e-3, "--lambda-sparse"),
    state_conditioned: bool = typer.Option(False, "--state-conditioned/--static-edges"),
    holdout: float = typer.Option(
      0.2, "--holdout", help="Fraction of episodes held out for the RMSE table."
    ),
    threshold: float = typer.Option(
      0.1, "--threshold", help="Normalised edge weight above which an edge is significant."
    ),
    seed: int = typer.Option(0, "--seed"),
    train_dtype: str = typer.Option(
      "float32",
      "--train-dtype",
      help="gnn activations while training: float32 | bfloat16 (mixed precision, for GPUs).",
    ),
  ) -> None:
    """Fit GNN-NCM (and/or the baselines) on the training split; write each model, its causal weights
    W (JSON), its learning curve, and the held-out linear-RMSE table (JSON + markdown)."""
    from c2net_jax.cli.common import (
      check_float,
      check_int,
      check_seed,
      config_from,
      note,
      setup_jax,
    )
    from c2net_jax.cli.outputs import check_output_dir
    from c2net_jax.ncm import MODELS, NCMConfig

    check_seed("--seed", seed)

    names = list(MODELS) if model == "all" else [model]
    if any(m not in MODELS for m in names):
      raise ValueError(f"--model must be one of {', '.join(MODELS)} or all, got {model!r}")
    if not 0.0 < holdout < 1.0:
      raise ValueError(f"--holdout must be in (0, 1), got {holdout!r}")
    for flag, value in (
      ("--seeds", seeds),
      ("--hidden", hidden),
      ("--layers", layers),
      ("--horizon", horizon),
      ("--epochs", epochs),
      ("--batch-size", batch_size),
    ):
      check_int(flag, value)
    check_float("--lr", lr, positive=True)
    check_float("--lambda-sparse", lambda_sparse, nonnegative=True)
    check_float("--threshold", threshold)
    if out.exists() and not out.is_dir():
      raise NotADirectoryError(f"--out {out} is a file, not a directory")
    options = locals()  # bound here: a comprehension has locals of its own
    configs = {
      m: config_from(
        NCMConfig,
        options,
        model=m,
        horizon=horizon if m == "gnn" else 1,
        train_dtype=train_dtype if m == "gnn" else "float32",
      )
      for m in names
    }
    check_output_dir("--out", out, force, "table.json", *names)
    setup_jax()
    from c2net_jax import storage
    from c2net_jax.data import Transitions
    from c2net_jax.graph import CausalGraph
    from c2net_jax.ncm.evaluation import block_markdown, evaluate_models, verdict

    dataset = Transitions.load(data)
    causal_graph = CausalGraph.load(graph)
    _check_fits(dataset, data, causal_graph, graph)
    train, test = dataset.split(holdout, seed=seed)
    if not len(train) or not len(test):
      raise ValueError(
        f"--data {data}: {len(dataset)} transition(s) are too few to fit on and hold some out "
        f"({len(train)} to fit on, {len(test)} held out)"
      )
    if batch_size > len(train):
      note(
        f"--batch-size {batch_size:,} is more than the {len(train):,} training rows of --data "
        f"{data}: each epoch is one batch of {len(train):,}"
      )

    def progress(event, info):
      print(
        f"[fit] {event} "
        + " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in info.items()),
        flush=True,
      )

    block, fitted = evaluate_models(
      train, test, causal_graph, configs, seeds=seeds, threshold=threshold, progress_fn=progress
    )
    for name, f in fitted.items():  # the model last: a directory with it holds all of them
      storage.write_json(
        out / name / "weights.json",
        {
          "action_names": list(f.graph.action_names),
          "reward_names": list(f.graph.reward_names),
          "W": f.precomputed_weights,
          "by_name": f.weights_dict(),
        },
      )
      storage.write_json(out / name / "curve.json", {k: v for k, v in f.curve.items()})
      f.save(out / name)
      print(f"[fit] {name}: W written to {out / name / 'weights.json'}")
    storage.write_json(out / "table.json", block)
    md = block_markdown(block)
    line = verdict(block)
    storage.write_text(out / "table.md", md + ("\n" + line + "\n" if line else ""))
    print(md)
    if line:
      print(line)

  @app.command("distil")
  def distil_command(
    ncm: Path = typer.Option(
      ..., "--ncm", help="A fitted NCM directory (`c2net fit`'s <out>/<model>)."
    ),
    data: Path = typer.Option(
      ..., "--data", help="Transitions .npz whose states are the regression inputs."
    ),
    out: Path = typer.Option(Path("runs/head"), "--out", help="Output directory."),
    force: ForceOpt = False,
    hidden: str = typer.Option(
      "256,256", "--hidden", help="Comma-separated layer widths of the MLP."
    ),
    steps: int = typer.Option(4000, "--steps", help="Adam steps."),
    states: int = typer.Option(
      16384,
      "--states",
      help="Dataset states whose exact W(s) are the targets (at most the dataset's: more takes them "
      "all, said on stderr).",
    ),
    seed: int = typer.Option(0, "--seed"),
  ) -> None:
    """Distil the NCM's state-dependent weights W(s) into a small MLP for mode state (`--head` of
    `c2net evaluate`/`sweep`); prints its held-out fidelity."""
    from c2net_jax.cli.common import check_int, check_seed, note, setup_jax
    from c2net_jax.cli.outputs import check_output_dir

    check_seed("--seed", seed)
    check_int("--steps", steps)
    check_int("--states", states)
    check_output_dir("--out", out, force, "head.npz", "head.json")
    setup_jax()
    from c2net_jax.data import Transitions
    from c2net_jax.ncm import FittedNCM
    from c2net_jax.ncm.head import HeadConfig, distill_weight_head

    try:
      widths = tuple(int(w) for w in hidden.split(","))
    except ValueError:
      raise ValueError(f"--hidden expects comma-separated integers, got {hidden!r}") from None
    config = HeadConfig(
      hidden=widths, steps=steps, states=states, seed=seed
    )  # validates before loading
    from c2net_jax import identity

    check_fit_model("--ncm", ncm)
    fitted, dataset = FittedNCM.load(ncm), Transitions.load(data)
    identity.check(f"--data {data}", dataset.identity, f"--ncm {ncm}", fitted.identity)
    if states > len(dataset):
      note(
        f"--states {states:,} is more than the {len(dataset):,} states of --data {data}: all of "
        "them are used"
      )
    head = distill_weight_head(fitted, dataset, config)
    head.save(out)
    f = head.fidelity
    print(
      f"[distil] held-out r2_state {f['r2_state']:.3f} (share of W's state-dependence captured; the "
      f"precomputed W scores 0), rel. error {f['rel_error']:.3f} (W's state variation {f['state_variation']:.3f}); "
      f"head written to {out}"
    )
