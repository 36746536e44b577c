"""Env steps/s of azureloong_forward at several batch sizes, as PPO would step it; compile time apart.

`env_throughput.py` with the AzureLoong defaults: Brax's training wrappers (episode limit and
auto-reset, since the humanoid falls within a second under random actions), actions uniform in
+-0.3 of the range. Writes benchmarks/results/env_throughput_azureloong_<device>.json.

  python benchmarks/env_throughput_azureloong.py --batch 1 64 1024                              # CPU
  python benchmarks/env_throughput_azureloong.py --batch 1024 4096 8192 --parallel-compile 3    # GPU
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_throughput import main  # noqa: E402

if __name__ == "__main__":
  main(
    default_envs=["azureloong_forward"],
    defaults={"auto_reset": True, "action_scale": 0.3, "steps": 50},
    out_stem="env_throughput_azureloong",
  )
