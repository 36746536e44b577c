"""`c2net train`: a Brax PPO/SAC baseline with checkpoints, metrics and a progress bar."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def parse_overrides(items: list[str]) -> dict:
  """`key=value` pairs; values are parsed as JSON when they can be (numbers, bools, lists)."""
  out = {}
  for item in items or []:
    if "=" not in item:
      raise ValueError(f"override {item!r} is not of the form key=value")
    key, value = item.split("=", 1)
    try:
      out[key.strip()] = json.loads(value)
    except json.JSONDecodeError:
      out[key.strip()] = value
  return out


def register(app: typer.Typer) -> None:
  @app.command("train")
  def train_command(
      env: str = typer.Option(..., "--env", help="Registered env name (see `c2net envs`)."),
      algo: str = typer.Option("ppo", "--algo", help="ppo or sac (Brax's implementations)."),
      preset: str = typer.Option("smoke", "--preset", help="smoke (CPU minutes) or paper (GPU budget)."),
      seed: int = typer.Option(0, "--seed"),
      out: Path = typer.Option(None, "--out", help="Run directory (default runs/<env>-<algo>-<preset>-s<seed>)."),
      num_evals: int = typer.Option(11, "--num-evals", help="Evaluations (and checkpoints) over the budget."),
      overrides: list[str] = typer.Argument(None, help="Brax train options as key=value, e.g. num_timesteps=50000."),
  ) -> None:
    """Train a baseline policy; writes config, spec, checkpoints, metrics.jsonl and run.json."""
    from c2net_jax.cli.common import setup_jax
    setup_jax()
    from c2net_jax.train import TrainConfig, train_baseline
    import envs
    envs.spec(env)  # unknown env -> clear error before anything else
    config = TrainConfig(env=env, algo=algo, preset=preset, seed=seed, num_evals=num_evals,
                         overrides=parse_overrides(overrides))
    total = config.brax_kwargs()["num_timesteps"]
    out = out or Path("runs") / f"{env}-{algo}-{preset}-s{seed}"
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
    with Progress(TextColumn("[bold]train[/] {task.description}"), BarColumn(), TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
                  TextColumn("{task.fields[sps]}"), TextColumn("eval {task.fields[ret]}"), TimeElapsedColumn(),
                  TimeRemainingColumn()) as bar:
      task = bar.add_task(f"{env}/{algo}", total=total, sps="", ret="-")

      def progress(step, record):
        sps = record.get("training/sps")
        ret = record.get("eval/episode_reward")
        bar.update(task, completed=step, sps=f"{sps:,.0f} steps/s" if sps else "",
                   ret=f"{ret:.1f}" if ret is not None else "-")

      run_dir = train_baseline(config, out, progress_fn=progress)
    run = json.loads((run_dir / "run.json").read_text())
    print(f"trained {env}/{algo} to step {run['final_step']}: final eval return {run['final_eval_return']:.2f} -> {run_dir}")
