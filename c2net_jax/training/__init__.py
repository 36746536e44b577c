"""Stage `train`: baseline policies with Brax's PPO and SAC in a resumable loop, and the policies
they leave.

- `train`: `train_baseline(config, run_dir)`, `resume(run_dir)`, `train_seeds`: a run directory.
- `config`, `presets`: what to train (`TrainConfig`), from a preset plus overrides.
- `options`: the loop's Brax keyword arguments as checked configs (`PPOConfig`, `SACConfig`).
- `program`, `loop`, `ppo`, `sac`: the loop's state and jitted programs; PPO's and SAC's epochs.
- `checkpoint`: checkpoints with exact resume.
- `policy`: every `--policy` loaded as a pure policy function (`load_policy`).
- `export`: a finished run as a compact baseline, or a portable training state.
"""
