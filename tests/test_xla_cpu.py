"""envs._xla_cpu: the XLA:CPU flag that avoids the batched-LAPACK deadlock, and that it is in effect."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from envs import _xla_cpu

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
  "before, opt_out, after, in_effect",
  [
    ("", "", _xla_cpu.FLAG, True),
    ("--xla_gpu_triton_gemm_any=true", "", f"--xla_gpu_triton_gemm_any=true {_xla_cpu.FLAG}", True),
    (
      "--xla_cpu_enable_concurrency_optimized_scheduler=true",
      "",
      "--xla_cpu_enable_concurrency_optimized_scheduler=true",
      False,
    ),
    (_xla_cpu.FLAG, "", _xla_cpu.FLAG, True),
    ("", "default", "", False),
  ],
)
def test_configure_appends_the_flag_unless_the_user_chose(
  monkeypatch, before, opt_out, after, in_effect
):
  monkeypatch.setenv("XLA_FLAGS", before)
  monkeypatch.setenv(_xla_cpu.OPT_OUT, opt_out)
  assert _xla_cpu.configure() is in_effect
  assert os.environ["XLA_FLAGS"] == after
  assert _xla_cpu.configure() is in_effect  # idempotent
  assert os.environ["XLA_FLAGS"] == after


def test_import_sets_the_flag_and_two_concurrent_batched_choleskys_finish():
  """Two independent batched Cholesky calls in one jitted function: on a 2-core CPU with XLA's default
  schedule this deadlocks in every run (benchmarks/cpu_lapack_deadlock.py); importing c2net_jax first
  must leave the process able to finish it. (On a larger CPU the default schedule may finish too.)"""
  sys.path.insert(0, str(ROOT / "benchmarks"))
  from cpu_lapack_deadlock import CHOLESKY_CASE

  code = (
    "import os\nimport c2net_jax\nfrom envs import _xla_cpu\n"
    "assert _xla_cpu.FLAG in os.environ['XLA_FLAGS'].split(), os.environ['XLA_FLAGS']\n"
    + CHOLESKY_CASE
  )
  env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", _xla_cpu.OPT_OUT)}
  env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
  p = subprocess.run(
    [sys.executable, "-c", code, "1792", "7", "2"],
    env=env,
    capture_output=True,
    text=True,
    timeout=120,
  )
  assert p.returncode == 0, p.stderr[-2000:]
  assert "done" in p.stdout
