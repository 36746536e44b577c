"""`c2net report`: one self-contained HTML page of one or several finished pipeline runs."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer


def register(app: typer.Typer) -> None:
  @app.command("report")
  def report_command(
    runs: Annotated[list[Path], typer.Argument(help="Finished `c2net pipeline` run directories.")],
    out: Annotated[
      Optional[Path],
      typer.Option(
        "--out", help="HTML file, .html (default RUN/report.html; required for several runs)."
      ),
    ] = None,
    force: Annotated[
      bool,
      typer.Option(
        "--force", help="Overwrite the page a previous report (or the pipeline) left at --out."
      ),
    ] = False,
    threshold: Annotated[
      float, typer.Option("--threshold", help="Graph edges kept above this normalised NCM weight.")
    ] = 0.1,
    explain: Annotated[
      bool,
      typer.Option(
        "--explain/--no-explain",
        help="Explain one decision when a run has no RUN/explain/ (rolls the policy out: a compile).",
      ),
    ] = True,
    episode: Annotated[int, typer.Option("--episode", help="Episode of the explanation.")] = 0,
    step: Annotated[int, typer.Option("--step", help="Step of the explanation.")] = 100,
    inline_video_mb: Annotated[
      float, typer.Option("--inline-video-mb", help="Videos up to this size are inlined.")
    ] = 16.0,
  ) -> None:
    """Summary table with CIs, figures, the causal graph (hover an edge for its weight), an
    explained decision and the run's videos (from `c2net video`), in one HTML file that needs no
    network."""
    from c2net_jax.cli.common import check_float, check_int, setup_jax
    from c2net_jax.cli.outputs import check_output_file

    check_int("--episode", episode, 0)
    check_int("--step", step, 0)
    check_float("--inline-video-mb", inline_video_mb, nonnegative=True)
    for run in runs:
      if not (run / "summary.json").is_file():
        raise ValueError(f"{run}: not a finished c2net pipeline run (no summary.json)")
    if out is None and len(runs) != 1:
      raise ValueError("report: give --out FILE.html when reporting several runs")
    from c2net_jax.report import explain as explain_lib
    from c2net_jax.report.html import page

    config = page.ReportConfig(threshold=threshold, inline_video_bytes=int(inline_video_mb * 2**20))
    flag, path = ("--out", out) if out is not None else ("report:", runs[0] / "report.html")
    check_output_file(flag, path, force, suffixes=(".html", ".htm"), example="report.html")
    setup_jax()
    t0 = time.perf_counter()
    explanations = [
      explain_lib.page_explanation(run, episode, step, threshold=threshold)
      if explain and explain_lib.written(run) is None
      else None
      for run in runs
    ]
    path = page.write(runs, out, config, explanations)
    size = path.stat().st_size / 2**20
    print(f"wrote {path} ({size:.2f} MiB, {len(runs)} run(s), {time.perf_counter() - t0:.1f} s)")
