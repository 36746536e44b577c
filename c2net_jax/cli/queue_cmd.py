"""`c2net queue run|land|status`: an ordered job list worked through on machines lent for minutes
at a time (`c2net_jax.jobqueue`)."""

from __future__ import annotations

from pathlib import Path

import typer

queue_app = typer.Typer(
  no_args_is_help=True,
  help="Work through an ordered job list in time-limited runs, each resuming from committed state.",
)


def register(app: typer.Typer) -> None:
  app.add_typer(queue_app, name="queue")


@queue_app.command("run")
def run_command(
  jobs: Path = typer.Argument(..., help="The job list (JSON; see `c2net_jax.jobqueue`)."),
  limit: float = typer.Option(
    ..., "--limit", help="Seconds this run may take in all (it keeps 30 s back to pack)."
  ),
  out: Path = typer.Option(
    ..., "--out", help="Where the job archives, queue.json and queue.log are written."
  ),
  state: Path = typer.Option(
    Path("experiments/gpu/state"), "--state", help="The jobs' state, relative to the repository."
  ),
  only: str = typer.Option(
    None, "--only", help="Comma-separated job ids: work on these alone (in the list's order)."
  ),
  retry: bool = typer.Option(
    False,
    "--retry",
    help="Try again the jobs whose last three attempts failed (skipped otherwise).",
  ),
) -> None:
  """Take the first unfinished jobs in order, resume each from its state, work until --limit."""
  from c2net_jax import jobqueue

  if not limit > 0:  # NaN too
    raise ValueError(f"--limit must be a number of seconds > 0, got {limit}")
  ids = tuple(i.strip() for i in only.split(",") if i.strip()) if only is not None else ()
  if only is not None and not ids:
    raise ValueError("--only needs one or more job ids")
  record = jobqueue.run(jobs, limit, out, state=state, only=ids, retry=retry)
  for a in record["attempts"]:
    what = "done" if a.get("finished") else f"step {a.get('to_step', '-')}"
    print(f"{a['id']}: {what} after {a['wall_s']:.0f} s")
  print(f"queue: {len(record['attempts'])} jobs worked on in {record['wall_s']:.0f} s -> {out}")


@queue_app.command("land")
def land_command(
  out: Path = typer.Argument(..., help="What a run wrote (its --out)."),
) -> None:
  """Unpack a run's job archives into the repository (then commit them)."""
  from c2net_jax import jobqueue

  for path in jobqueue.land(out):
    print(path)


@queue_app.command("status")
def status_command(
  jobs: Path = typer.Argument(..., help="The job list (JSON)."),
  state: Path = typer.Option(
    Path("experiments/gpu/state"), "--state", help="The jobs' state, relative to the repository."
  ),
) -> None:
  """How far each job got: done, steps trained, attempts, device seconds spent."""
  from c2net_jax import jobqueue

  print(jobqueue.status_table(jobs, state=state))
