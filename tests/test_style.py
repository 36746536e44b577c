"""The tree is formatted and linted as `pyproject.toml` configures ruff (2-space indents, 100 columns)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
  exe = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
  if not Path(exe).exists():
    pytest.fail("ruff is not installed (it is in the test extra: pip install -e '.[test]')")
  return [exe]


@pytest.mark.parametrize(
  "args", [["format", "--check", "."], ["check", "."]], ids=["format", "lint"]
)
def test_ruff(args):
  done = subprocess.run(_ruff() + args, cwd=ROOT, capture_output=True, text=True)
  assert done.returncode == 0, done.stdout + done.stderr
