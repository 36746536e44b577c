"""The `c2net` command line: `app` (the typer app, built in `app`) and `main`, its entry point.
Each stage's commands live in their own module beside this one (`<stage>_cmd.py`)."""

from c2net_jax.cli.app import app, main

__all__ = ["app", "main"]
