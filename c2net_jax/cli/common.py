"""Helpers shared by the CLI command modules: error reporting and JAX setup."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

# Errors a user can cause; anything else is a bug and keeps its traceback.
USER_ERRORS = (ValueError, FileNotFoundError, FileExistsError, KeyError, NotADirectoryError, PermissionError)


def run_app(app: typer.Typer, argv: list[str] | None = None) -> int:
  """Runs the typer app; user errors become one line on stderr and exit code 2."""
  try:
    app(args=argv)  # standalone: usage errors are printed by click and exit 2
  except SystemExit as e:
    return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
  except USER_ERRORS as e:
    msg = e.args[0] if isinstance(e, KeyError) and e.args else e
    print(f"c2net: error: {msg}", file=sys.stderr)
    return 2
  except KeyboardInterrupt:
    print("c2net: interrupted (finished work is kept; rerun to resume)", file=sys.stderr)
    return 130
  return 0


def setup_jax(cache_dir: str | None = None) -> None:
  """Enables JAX's persistent compilation cache (outside any checkout) before the first compile."""
  import jax
  cache = cache_dir or os.environ.get("C2NET_JAX_CACHE") or os.environ.get("JAX_COMPILATION_CACHE_DIR") \
      or str(Path.home() / ".cache" / "c2net-jax" / "xla")
  jax.config.update("jax_compilation_cache_dir", cache)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
