"""Packs pipeline run directories for a GPU job that only re-evaluates them (copy the archive to gpu_carry/ there).

    python experiments/gpu/pack_runs.py runs/smoke/hopper-ppo runs/smoke/walker2d-sac ... --out gpu_carry/smoke-runs.tgz

Paths inside the archive are relative to the runs' common parent's parent (runs/smoke/x -> smoke/x),
so `tar xzf ... -C runs` restores them. Left out: collected transitions (not needed once the NCM is
fitted), figures (the report stage draws them again), training resume state (`loop_state.npz`, the replay buffer included) and every checkpoint
but the latest of each training run (the one `load_policy` loads), which keeps the archive to a few MB.
"""

from __future__ import annotations

import argparse
import tarfile
from pathlib import Path


def keep(path: Path, latest: dict[Path, Path]) -> bool:
  if path.name in ("transitions.npz", "loop_state.npz") or path.suffix == ".png":
    return False
  for ckpts, newest in latest.items():
    if ckpts in path.parents and path != newest and newest not in path.parents:
      return False
  return True


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("runs", nargs="+", type=Path)
  p.add_argument("--out", type=Path, required=True)
  args = p.parse_args()
  args.out.parent.mkdir(parents=True, exist_ok=True)
  with tarfile.open(args.out, "w:gz") as tar:
    for run in args.runs:
      run = run.resolve()
      if not (run / "stages").is_dir():
        raise SystemExit(f"error: {run} is not a pipeline run directory (no stages/)")
      latest = {
        c: max(c.iterdir()) for c in run.glob("stages/train-*/run/checkpoints") if any(c.iterdir())
      }
      for path in sorted(run.rglob("*")):
        if path.is_file() and keep(path, latest):
          tar.add(path, arcname=str(path.relative_to(run.parent.parent)), recursive=False)
  print(f"{args.out}: {args.out.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
  main()
