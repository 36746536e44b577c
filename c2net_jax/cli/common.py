"""What the CLI command modules share: error reporting, option checks, the options several commands
take (declared once, as annotated types) and JAX setup. Output directory checks are in `outputs`."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

PROG = "c2net"

# Errors a user can cause; anything else is a bug and keeps its traceback.
USER_ERRORS = (
  ValueError,
  FileNotFoundError,
  FileExistsError,
  IsADirectoryError,
  KeyError,
  NotADirectoryError,
  PermissionError,
)


def _click_modules() -> list[Any]:
  """The click exception modules typer may raise from: its vendored copy (typer >= 0.2x) and/or click."""
  mods = []
  for name in ("typer._click.exceptions", "click.exceptions"):
    try:
      mods.append(__import__(name, fromlist=["ClickException"]))
    except ImportError:
      continue
  return mods


def _classes(attr: str) -> tuple[type, ...]:
  return tuple({getattr(m, attr) for m in _click_modules() if hasattr(m, attr)})


def one_line(text: Any) -> str:
  """`text` as one line: its non-blank lines, stripped, joined by a space."""
  return " ".join(line.strip() for line in str(text).splitlines() if line.strip())


def error(message: Any) -> None:
  print(f"{PROG}: error: {one_line(message)}", file=sys.stderr)


def _usage_message(e: Exception) -> str:
  msg = one_line(e.format_message())  # type: ignore[attr-defined]
  ctx = getattr(e, "ctx", None)
  if ctx is not None and ctx.command.get_help_option(ctx) is not None:
    msg += f" (see '{ctx.command_path} --help')"
  elif ctx is None:
    msg += f" (see '{PROG} --help')"
  return msg


def run_app(app: typer.Typer, argv: list[str] | None = None) -> int:
  """Runs the typer app; usage and user errors become one line on stderr and exit code 2."""
  no_args_help, click_errors, aborts = (
    _classes("NoArgsIsHelpError"),
    _classes("ClickException"),
    _classes("Abort"),
  )
  try:
    rv = app(args=argv, prog_name=PROG, standalone_mode=False)
  except SystemExit as e:
    return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
  except (
    no_args_help
  ) as e:  # `c2net` alone: the help (already printed by typer's rich help) and exit 2
    text = e.format_message()
    if text.strip():
      print(text)
    return 2
  except click_errors as e:
    error(_usage_message(e))
    return 2
  except aborts as e:
    if isinstance(e.__cause__, EOFError):  # typer turns an EOFError raised by a command into Abort
      raise e.__cause__
    print(f"{PROG}: aborted", file=sys.stderr)
    return 1
  except USER_ERRORS as e:
    error(e.args[0] if isinstance(e, KeyError) and e.args else e)
    return 2
  except OSError as e:  # disk full, read-only file system, I/O error: what was written stays whole
    where = f": {e.filename}" if e.filename else ""
    error(f"{e.strerror or e}{where} (finished results are kept)")
    return 2
  except KeyboardInterrupt:
    print(f"{PROG}: interrupted (finished work is kept; rerun to resume)", file=sys.stderr)
    return 130
  except Exception as e:  # XLA out of memory: too many envs or steps at once, not a bug
    text = str(e)
    if type(e).__name__ not in ("JaxRuntimeError", "XlaRuntimeError") or not text.startswith(
      "RESOURCE_EXHAUSTED"
    ):
      raise
    error(
      f"{text.splitlines()[0]} (finished results are kept; use fewer envs or steps, or --env-chunk)"
    )
    return 2
  return rv if isinstance(rv, int) and not isinstance(rv, bool) else 0


def parse_overrides(items: list[str]) -> dict:
  """`key=value` pairs; values are parsed as JSON when they can be (numbers, bools, lists), else
  kept as text. An item without "=" or a key, or a key given twice, is a ValueError."""
  out = {}
  for item in items or []:
    if "=" not in item:
      raise ValueError(f"override {item!r} is not of the form key=value")
    key, value = item.split("=", 1)
    key = key.strip()
    if not key:
      raise ValueError(f"override {item!r} has no key (key=value)")
    if key in out:
      raise ValueError(f"override {key} is given twice; give it once")
    try:
      out[key] = json.loads(value)
    except json.JSONDecodeError:
      out[key] = value
  return out


def config_from(cls: type, options: dict[str, Any], **given: Any) -> Any:
  """The frozen config `cls` from a command's options that share its field names (the options are
  named after the config's fields, so each is passed once), `given` setting or replacing fields."""
  names = {f.name for f in dataclasses.fields(cls)}
  return cls(**{k: v for k, v in options.items() if k in names and k not in given}, **given)


def note(message: Any) -> None:
  """One line on stderr about a value the command adjusted or a file it passed over."""
  print(f"{PROG}: note: {one_line(message)}", file=sys.stderr)


# The largest count an option takes: JAX indexes (steps, envs, rows) with 32-bit integers.
INT_MAX = 2**31 - 1


def check_int(flag: str, value: Any, minimum: int | None = 1, maximum: int = INT_MAX) -> None:
  """ValueError naming `flag` unless `value` is an integer in [`minimum`, `maximum`] (`minimum`
  None: the lower bound is checked elsewhere)."""
  low = minimum is not None and isinstance(value, int) and value < minimum
  if isinstance(value, bool) or not isinstance(value, int) or low:
    raise ValueError(f"{flag} must be an integer >= {minimum}, got {value!r}")
  if value > maximum:
    raise ValueError(f"{flag} must be an integer <= {maximum:,}, got {value:,}")


# The largest seed: JAX and NumPy take seeds of 64 bits.
SEED_MAX = 2**63 - 1


def check_seed(flag: str, value: Any) -> None:
  """ValueError naming `flag` unless `value` is a seed: an integer in [0, `SEED_MAX`]."""
  check_int(flag, value, 0, SEED_MAX)


def check_float(
  flag: str, value: Any, *, positive: bool = False, nonnegative: bool = False
) -> None:
  """ValueError naming `flag` unless `value` is a finite number (and > 0 / >= 0 when asked)."""
  ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
  if ok and positive:
    ok = value > 0
  if ok and nonnegative:
    ok = value >= 0
  if not ok:
    what = "a finite number" + (" > 0" if positive else " >= 0" if nonnegative else "")
    raise ValueError(f"{flag} must be {what}, got {value!r}")


FORCE_HELP = "Overwrite the result a previous run left in --out."


# --- options several commands take ------------------------------------------------------------------
# Each is the option's name and help; the command gives its default. Options a command leaves out
# take its config's default (`EvalConfig`, `SweepConfig`, `PipelineConfig`).

POLICY_NETWORK_HELP = (
  "A Brax-saved --policy's network, over its sidecar <file>.json: key=value pairs, e.g. "
  "env=hopper,algo=sac,hidden=256x256,activation=relu,normalize=true (other keys: Brax's "
  "network_factory_kwargs; hidden sizes default to the params' own), or a JSON file of that form."
)
PolicyNetworkOpt = Annotated[
  Optional[str], typer.Option("--policy-network", help=POLICY_NETWORK_HELP)
]
PresetOpt = Annotated[
  str,
  typer.Option(
    "--preset",
    help="smoke (CPU minutes), sb3 (the zoo's MuJoCo budgets and settings, trained baselines) or "
    "paper (GPU budget).",
  ),
]
ModeOpt = Annotated[
  Optional[str], typer.Option("--mode", help="Correction mode: precomputed (the default) or state.")
]
RewardOpt = Annotated[
  Optional[str],
  typer.Option(
    "--reward", help="Reward variable to correct for: total (the default) or a component."
  ),
]
WeightingOpt = Annotated[
  Optional[str],
  typer.Option(
    "--weighting",
    help="effect (c = W m, the paper's reading; the default), aligned (sign(a) W m) or gain "
    "(a W m: the derivative of the predicted return w.r.t. each log-gain).",
  ),
]
PolicyModeOpt = Annotated[
  Optional[str],
  typer.Option(
    "--policy-mode",
    help="deterministic (tanh of the Gaussian mean, the default) or stochastic (actions sampled "
    "from the policy distribution, as Brax's training evaluation does; all arms share the noise).",
  ),
]
StateRefreshOpt = Annotated[
  Optional[int],
  typer.Option(
    "--state-refresh",
    help="Mode state: recompute the NCM weights every N steps and hold them in between "
    "(1: every step, the paper's; N divides the NCM's per-step cost by N).",
  ),
]
TestOpt = Annotated[
  str, typer.Option("--test", help="CI test: fisherz (linear) or rff (nonlinear, RCIT-style).")
]
ActionSquaresOpt = Annotated[
  bool,
  typer.Option(
    "--action-squares",
    help="fisherz: also test each action's squared deviation from its mean (finds effects "
    "symmetric in an action, e.g. a quadratic control cost).",
  ),
]
DevicesOpt = Annotated[
  int,
  typer.Option(
    "--devices",
    help="Local devices to split the envs over (0: all; the same numbers to float tolerance).",
  ),
]
EnvChunkOpt = Annotated[
  Optional[int],
  typer.Option(
    "--env-chunk",
    help="Step the envs of each arm in sequential chunks of this many (a divisor of the envs), "
    "for batches too large for device memory at once; the same episodes up to float rounding.",
  ),
]
ForceOpt = Annotated[bool, typer.Option("--force", help=FORCE_HELP)]
RunOpt = Annotated[Path, typer.Option("--run", help="A finished `c2net pipeline` run directory.")]
EpisodeOpt = Annotated[int, typer.Option("--episode", help="Episode (its reset seed).")]
EpisodeSeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the episodes' reset keys.")]


def setup_jax(cache_dir: str | None = None) -> None:
  """Enables JAX's persistent compilation cache (outside any checkout) before the first compile."""
  import jax

  cache = (
    cache_dir
    or os.environ.get("C2NET_JAX_CACHE")
    or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    or str(Path.home() / ".cache" / "c2net-jax" / "xla")
  )
  jax.config.update("jax_compilation_cache_dir", cache)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  from c2net_jax import distributed

  distributed.initialize()  # a multi-process run when its environment variables are set
