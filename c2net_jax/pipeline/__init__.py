"""`c2net pipeline`: every stage from training to the report, resumable, into one run directory.

- `run`: `run_pipeline(config, out)`, and the checks of its output directory and devices.
- `config`, `presets`: what the pipeline runs (`PipelineConfig`), from a preset plus overrides.
- `stages`: one function per stage (train, collect, discover, fit, head, sweep, report).
- `correction`: `fit_correction`, the stages after training in memory, for any policy function.

The run directory's layout is `c2net_jax.run_dir.RunDir`.
"""

from c2net_jax.pipeline.config import PipelineConfig, check_policy_dir, policy_run
from c2net_jax.pipeline.correction import CorrectedPolicy, fit_correction
from c2net_jax.pipeline.presets import PRESETS
from c2net_jax.pipeline.run import check_devices, check_out, run_pipeline

__all__ = [
  "PRESETS",
  "CorrectedPolicy",
  "PipelineConfig",
  "check_devices",
  "check_out",
  "check_policy_dir",
  "fit_correction",
  "policy_run",
  "run_pipeline",
]
