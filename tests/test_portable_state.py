"""A PPO run travels as its portable state (no env states): a time-limited run stops after whole
epochs, `export_state` keeps params, optimiser state, normaliser, counters and keys bit for bit,
and `resume` draws the env states anew from the state's own key and trains on."""

from __future__ import annotations

import shutil

import jax
import numpy as np
import pytest

import envs
from c2net_jax import storage
from c2net_jax.training import loop as train_loop
from c2net_jax.training.export import export_state
from c2net_jax.training.train import TrainConfig, resume, train_baseline

pytestmark = pytest.mark.optimized  # a training of tens of thousands of steps (see conftest)


def _program(run):
  kwargs = storage.read_json(run / "config.json")["brax_kwargs"]
  return train_loop.make_program(envs.make("causal_chain"), "ppo", kwargs)


def test_portable_state_resumes_and_trains_on(tmp_path):
  config = TrainConfig(
    env="causal_chain", algo="ppo", num_evals=4, overrides={"num_timesteps": 60_000}
  )
  run = tmp_path / "run"
  train_baseline(config, run, time_limit_s=1e-6)  # a fresh run trains one epoch, then stops
  steps = train_loop.resume_steps(run / "checkpoints")
  assert len(steps) == 1 and not (run / "run.json").exists()
  resume(run, time_limit_s=1e-6)  # that epoch's time does not fit: nothing more is trained
  assert train_loop.resume_steps(run / "checkpoints") == steps
  step = steps[0]

  exported = export_state(run, tmp_path / "exported")
  names = {p.name for p in exported.rglob("*")}
  assert train_loop.PORTABLE_STATE in names and train_loop.LOOP_STATE not in names
  assert "tensorboard" not in names
  ckpt = f"{step:012d}"
  program = _program(run)
  full, _ = train_loop.load_checkpoint(run / "checkpoints" / ckpt, program)
  travelled, meta = train_loop.load_portable(exported / "checkpoints" / ckpt, program)
  for a, b in zip(
    jax.tree.leaves(train_loop.portable(full)), jax.tree.leaves(train_loop.portable(travelled))
  ):
    np.testing.assert_array_equal(a, b)  # params, optimiser state, normaliser, keys, counters
  assert jax.tree.structure(full.env_state) == jax.tree.structure(travelled.env_state)
  assert (
    meta["curve"]
    == storage.read_json(run / "checkpoints" / ckpt / "loop_state.json")["meta"]["curve"]
  )

  # Resumed twice from the same portable state: the same env states are drawn, the same run.
  a, b = (shutil.copytree(exported, tmp_path / name) for name in ("a", "b"))
  for d in (a, b):
    resume(d)
  ra, rb = storage.read_json(a / "run.json"), storage.read_json(b / "run.json")
  assert ra["env_states_drawn_at"] == [step] == rb["env_states_drawn_at"]
  assert ra["final_step"] == 61_440  # three epochs of 20,480 steps
  assert ra["eval_curve"] == rb["eval_curve"]
  (first, r0), (_, r_end) = ra["eval_curve"][0], ra["eval_curve"][-1]
  assert first == 0 and r_end > r0 + 100, ra["eval_curve"]  # it trained on
  final = f"{ra['final_step']:012d}"
  za, zb = (storage.read_npz(d / "checkpoints" / final / train_loop.LOOP_STATE) for d in (a, b))
  assert za.keys() == zb.keys()
  for k in za:
    np.testing.assert_array_equal(za[k], zb[k])
  # The portable state is what travels: the full state also holds every env's state.
  assert (exported / "checkpoints" / ckpt / train_loop.PORTABLE_STATE).stat().st_size < (
    run / "checkpoints" / ckpt / train_loop.LOOP_STATE
  ).stat().st_size


def test_export_state_refuses_what_it_cannot_carry(tmp_path):
  run = tmp_path / "run"
  (run / "checkpoints").mkdir(parents=True)
  storage.write_json(run / "config.json", {"train": {"algo": "sac"}})
  storage.write_json(run / "spec.json", {})
  with pytest.raises(FileNotFoundError, match="replay buffer does not travel"):
    export_state(run, tmp_path / "out")
  storage.write_json(run / "run.json", {})
  with pytest.raises(FileExistsError, match="finished run"):
    export_state(run, tmp_path / "out")


def test_seeds_resume_side_by_side_as_each_alone(tmp_path, capsys):
  """`resume_seeds`: runs of seeds 0 and 1 (trained side by side, stopped after one epoch and
  carried as portable states) continue side by side, first from their portable states (env states
  drawn anew) and, stopped again, from their full states, to what each seed's own `resume` gives
  (up to float rounding). Runs of other configs are refused (exit 2, one line)."""
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app
  from c2net_jax.training.train import resume_seeds, train_seeds

  config = TrainConfig(
    env="causal_chain", algo="ppo", num_evals=4, overrides={"num_timesteps": 60_000}
  )
  stopped = train_seeds(config, [0, 1], [tmp_path / "s0", tmp_path / "s1"], time_limit_s=1e-6)
  (step,) = train_loop.resume_steps(stopped[0] / "checkpoints")
  carried = [export_state(d, tmp_path / f"carried{i}") for i, d in enumerate(stopped)]
  alone = [shutil.copytree(d, tmp_path / f"alone{i}") for i, d in enumerate(carried)]

  other = shutil.copytree(carried[1], tmp_path / "other")
  saved = storage.read_json(other / "config.json")
  saved["brax_kwargs"]["learning_rate"] = 1e-3
  storage.write_json(other / "config.json", saved)
  assert run_app(app, ["train", "--resume", str(carried[0]), str(other)]) == 2
  err = capsys.readouterr().err.strip()
  assert "are runs of different configs" in err and len(err.splitlines()) == 1, err

  for d in alone:
    resume(d)
  resume_seeds(carried, stop_after=1)  # from the portable states
  assert train_loop.resume_steps(carried[0] / "checkpoints")[-1] == 2 * step
  assert run_app(app, ["train", "--resume", *map(str, carried)]) == 0  # from the full states
  for d, ref in zip(carried, alone):
    run, ref_run = storage.read_json(d / "run.json"), storage.read_json(ref / "run.json")
    assert run["seeds_trained_together"] == [0, 1] and run["env_states_drawn_at"] == [step]
    assert run["checkpoint_steps"] == ref_run["checkpoint_steps"] and run["final_step"] == 61_440
    final = f"{run['final_step']:012d}"
    za, zb = (storage.read_npz(x / "checkpoints" / final / train_loop.LOOP_STATE) for x in (d, ref))
    for k in za:
      if np.issubdtype(za[k].dtype, np.floating):
        np.testing.assert_allclose(za[k], zb[k], rtol=1e-3, atol=1e-4)
      else:
        np.testing.assert_array_equal(za[k], zb[k])


def test_time_limit_estimate_drops_the_compiling_epoch():
  """The next epoch's expected seconds for `--time-limit`: the first epoch of a call compiles, so
  once a later one is timed the estimate is the longest of those (on a GPU, hopper `paper` compiles
  for about 45 s against 22 s epochs: counting the first would stop a short run epochs early)."""
  assert train_loop.epoch_estimate([], 0.0) == 0.0  # fresh: the first epoch always runs
  assert train_loop.epoch_estimate([], 30.0) == 30.0  # resumed: the clock's mean epoch
  assert train_loop.epoch_estimate([67.0], 0.0) == 67.0  # only the compiling epoch is known
  assert train_loop.epoch_estimate([67.0], 80.0) == 80.0
  assert train_loop.epoch_estimate([67.0, 22.0, 24.0], 30.0) == 24.0
