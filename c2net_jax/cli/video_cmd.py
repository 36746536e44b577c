"""`c2net video`: the uncorrected and the corrected policy of a finished run, side by side."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from c2net_jax.cli.common import EpisodeOpt, EpisodeSeedOpt, RunOpt


def register(app: typer.Typer) -> None:
  @app.command("video")
  def video_command(
    run: RunOpt,
    episode: EpisodeOpt = 0,
    steps: Annotated[int, typer.Option("--steps", help="Env steps to roll out.")] = 300,
    out: Annotated[
      Optional[Path], typer.Option("--out", help="Output directory (default RUN/video).")
    ] = None,
    fps: Annotated[int, typer.Option("--fps", help="Playback frames per second.")] = 30,
    stride: Annotated[
      Optional[int],
      typer.Option("--stride", help="Env steps per frame (default: real time at --fps)."),
    ] = None,
    width: Annotated[int, typer.Option("--width", help="Width of each half, pixels.")] = 320,
    height: Annotated[int, typer.Option("--height", help="Height of each half, pixels.")] = 240,
    camera: Annotated[str, typer.Option("--camera", help="A camera of the env's model.")] = "track",
    formats: Annotated[
      str, typer.Option("--formats", help="Comma-separated: mp4, gif or both.")
    ] = "mp4,gif",
    seed: EpisodeSeedOpt = 0,
    force: Annotated[
      bool,
      typer.Option("--force", help="Overwrite the episode's video a previous run left in --out."),
    ] = False,
  ) -> None:
    """Render the uncorrected and the corrected policy (the run's reported lambda, tau) from the
    same initial state side by side: OUT/episodeE.mp4, .gif and .json (returns, fall steps, timings).
    Offscreen OpenGL: MUJOCO_GL=egl (default) or osmesa."""
    from c2net_jax.cli.common import check_int, check_seed, config_from, setup_jax
    from c2net_jax.cli.outputs import check_output_dir

    check_seed("--seed", seed)
    for flag, value, low in (
      ("--episode", episode, 0),
      ("--steps", steps, 1),
      ("--fps", fps, 1),
      ("--width", width, 16),
      ("--height", height, 16),
      *((("--stride", stride, 1),) if stride is not None else ()),
    ):
      check_int(flag, value, low)
    if not (run / "summary.json").is_file():
      raise ValueError(f"--run {run}: not a finished c2net pipeline run (no summary.json)")
    from c2net_jax.report.video import episode as video

    config = config_from(
      video.VideoConfig,
      locals(),
      formats=tuple(f.strip().lower() for f in formats.split(",") if f.strip()),
    )
    where = Path(out) if out is not None else run / "video"
    stem = f"episode{episode}"
    check_output_dir("--out", where, force, f"{stem}.json", f"{stem}.mp4", f"{stem}.gif")
    setup_jax()
    rec = video.make_video(run, out, config)
    ret = rec["return"]
    print(
      f"{rec['env']} episode {episode}: return {ret['uncorrected']:.2f} uncorrected, "
      f"{ret['corrected']:.2f} corrected (lambda={rec['correction']['lam']:g}, "
      f"tau={rec['correction']['tau']:g}) over {steps} steps; {rec['frames']} frames of "
      f"{rec['size'][0]}x{rec['size'][1]} ({rec['render_s_per_frame'] * 1000:.1f} ms per frame, "
      f"{rec['gl_backend']}) -> {where} ({', '.join(rec['files'].values())})"
    )
