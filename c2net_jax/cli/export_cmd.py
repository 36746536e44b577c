"""`c2net export`: a finished run as a compact baseline (`c2net_jax.training.export`), an unfinished
PPO run as a portable training state, or a finished pipeline run's corrected policy as one file
(`--corrected`)."""

from __future__ import annotations

import os
from pathlib import Path

import typer


def _remove_killed_exports(out: Path) -> None:
  """Removes the staging directories (`.tmp-<name>-<pid>` beside `out`) that killed exports into
  `out` left; one whose process still runs is kept."""
  import re
  import shutil

  if not out.parent.is_dir():
    return
  pattern = re.compile(rf"^\.tmp-{re.escape(out.name)}-(\d+)$")
  for p in out.parent.iterdir():
    m = pattern.match(p.name)
    if not m or not p.is_dir():
      continue
    try:
      os.kill(int(m.group(1)), 0)
    except ProcessLookupError:
      shutil.rmtree(p, ignore_errors=True)
    except OSError:
      pass


def _check_export_params(run: Path, state: bool) -> None:
  """Before any work: the params of every checkpoint `c2net export` copies load (a damaged one is
  named in one line, not met halfway through the export)."""
  from c2net_jax.training import checkpoint as loop_checkpoint
  from c2net_jax import storage
  from c2net_jax.training.policy import checkpoint_steps, load_params

  if state:
    portable = loop_checkpoint.portable_steps(run / "checkpoints")
    steps = [s for s in checkpoint_steps(run) if portable and s <= portable[-1]]
  elif (run / "run.json").is_file():
    info = storage.read_json(run / "run.json")
    snaps = [s for s in info.get("snapshots", {}).values() if s is not None]
    steps = sorted({int(info["final_step"]), *map(int, snaps)})
  else:
    return  # refused by the export itself
  for step in steps:
    load_params(run / "checkpoints" / f"{step:012d}")


def register(app: typer.Typer) -> None:
  @app.command("export")
  def export_command(
    run: Path = typer.Argument(
      ...,
      help="A finished `c2net train` run directory (an unfinished one with --state; a finished "
      "pipeline run with --corrected).",
    ),
    out: Path = typer.Option(
      ..., "--out", help="The compact baseline's directory (must not exist)."
    ),
    state: bool = typer.Option(
      False,
      "--state",
      help="Export an unfinished PPO run as a portable training state: every checkpoint's params "
      "and the newest's optimiser state, normaliser, counters and keys (no env states), a run "
      "directory that `c2net train --resume` continues.",
    ),
    episodes: int = typer.Option(
      64,
      "--episodes",
      help="Deterministic episodes for the final return "
      "(the run's own final_return is kept when it has at least as many).",
    ),
    reference_episodes: int = typer.Option(
      16, "--reference-episodes", help="Episodes of the reference return that tests repeat."
    ),
    corrected: bool = typer.Option(
      False,
      "--corrected",
      help="RUN is a finished pipeline run (mode precomputed): export its corrected policy (base "
      "policy, W, lambda and tau) as OUT/corrected_policy.npz, which `--policy` takes and "
      "`c2net_jax.training.policy.load_corrected` loads; the run's chosen (lambda, tau) unless given.",
    ),
    lam: float = typer.Option(None, "--lambda", help="With --corrected: this lambda (with --tau)."),
    tau: float = typer.Option(None, "--tau", help="With --corrected: this tau (with --lambda)."),
  ) -> None:
    """Write a finished run's final and snapshot policies (params only) with its config, curve and returns."""
    from c2net_jax.cli.common import setup_jax

    if (lam is not None or tau is not None) and not corrected:
      raise ValueError("--lambda and --tau choose the setting of --corrected")
    if corrected:
      if state:
        raise ValueError("--corrected and --state export different things; give one")
      from c2net_jax.cli.outputs import check_writable

      check_writable("--out", out)
      setup_jax()
      from c2net_jax.training import export, policy

      path = export.export_corrected(run, out, lam, tau)
      c = policy.read_meta(path)["correction"]
      print(
        f"corrected policy (lambda={c['lam']:g}, tau={c['tau']:g}"
        + (", the policy itself: lambda = 0 was chosen" if c["lam"] == 0 else "")
        + f") -> {path}"
      )
      return
    from c2net_jax.cli.outputs import check_writable

    check_writable("--out", out)
    _remove_killed_exports(out)
    _check_export_params(run, state)
    setup_jax()
    from c2net_jax.training import export as baseline

    if state:
      path = baseline.export_state(run, out)
      size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
      from c2net_jax.training import checkpoint as loop_checkpoint

      step = loop_checkpoint.portable_steps(path / "checkpoints")[-1]
      print(
        f"portable training state at step {step:,} ({size / 2**20:.1f} MiB): continue with "
        f"`c2net train --resume {path}` -> {path}"
      )
      return

    path = baseline.export_baseline(
      run, out, final_episodes=episodes, reference_episodes=reference_episodes
    )
    info = baseline.read_baseline(path)
    f = info["final_return"]
    print(
      f"{info['env']}/{info['algo']} ({info['preset']}, step {info['final_step']}): deterministic return "
      f"{f['return_mean']:.2f} +- {f['return_std']:.2f} over {f['episodes']} episodes, fall rate "
      f"{f['fall_rate']:.2f} -> {path}"
    )
