"""The `c2net` typer app: every stage's command module registered on it, and `main`.

Errors a user can cause (bad options, missing files, wrong env) are reported as one line on stderr
with exit code 2; nothing from deep inside JAX reaches the terminal for them.
"""

from __future__ import annotations

import importlib
import sys

import typer

app = typer.Typer(
  add_completion=False,
  no_args_is_help=True,
  pretty_exceptions_enable=False,
  help="C2-Net: causal correction of RL policies, in JAX/MJX.",
)


@app.callback()
def _root() -> None:
  """C2-Net: causal correction of RL policies, in JAX/MJX."""


# Stage command modules, in pipeline order; each defines `register(app)`.
_COMMAND_MODULES = (
  "envs_cmd",
  "train_cmd",
  "export_cmd",
  "collect_cmd",
  "discover_cmd",
  "fit_cmd",
  "evaluate_cmd",
  "pipeline_cmd",
  "explain_cmd",
  "render_cmd",
  "video_cmd",
  "report_cmd",
  "queue_cmd",
)

for _name in _COMMAND_MODULES:
  try:
    _module = importlib.import_module(f"c2net_jax.cli.{_name}")
  except ModuleNotFoundError as _e:
    if _e.name != f"c2net_jax.cli.{_name}":
      raise
    continue
  _module.register(app)


def main(argv: list[str] | None = None) -> None:
  from c2net_jax.cli.common import run_app

  sys.exit(run_app(app, argv))
