"""PPO and SAC baselines on causal_chain: they learn, match Brax's own `ppo.train` / `sac.train`,
checkpoints load, a wrong env is refused, a run stopped after its first checkpoint resumes to
the same final state as an uninterrupted one, and which epochs are evaluated changes no state."""

from __future__ import annotations

import flax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from c2net_jax import storage
from c2net_jax.training import loop as train_loop
from c2net_jax.training.policy import load_policy
from c2net_jax.training.train import TrainConfig, resume, train_baseline, train_seeds

# Trainings of tens of thousands of steps: run time outweighs compile time (see conftest).
pytestmark = pytest.mark.optimized

BUDGET = {"ppo": 60_000, "sac": 12_000}


def _config(algo: str, **kwargs) -> TrainConfig:
  return TrainConfig(
    env="causal_chain", algo=algo, num_evals=4, overrides={"num_timesteps": BUDGET[algo]}, **kwargs
  )


def _full_run(algo, tmp_path_factory):
  return algo, train_baseline(_config(algo), tmp_path_factory.mktemp(algo) / "run")


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
  return _full_run("ppo", tmp_path_factory)


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
  return _full_run("sac", tmp_path_factory)


@pytest.fixture(scope="module", params=["ppo", "sac"])
def run(request):
  return request.getfixturevalue(f"{request.param}_run")


def test_baseline_improves(run):
  algo, out = run
  r = storage.read_json(out / "run.json")
  first, last = r["eval_curve"][0][1], r["eval_curve"][-1][1]
  assert last > first + 100, f"{algo}: eval return {first:.1f} -> {last:.1f}"
  assert set(r["snapshots"]) == {"0.1", "0.25", "0.5"}
  assert len(r["checkpoint_steps"]) == 3  # one per epoch
  metrics = storage.read_jsonl(out / "metrics.jsonl")
  assert len(metrics) == 4  # step 0 and one per epoch
  # The smoke preset evaluates at step 0 and after the last epoch only.
  assert [m["step"] for m in metrics if "eval/episode_reward" in m] == [0, r["final_step"]]
  assert any((out / "tensorboard").iterdir())


def test_load_policy_is_pure_and_matches_spec(run):
  _, out = run
  policy_fn, params, spec = load_policy(out, expect_spec=envs.spec("causal_chain"))
  obs = jnp.linspace(-1, 1, spec.obs_size)
  a1 = jax.jit(policy_fn)(params, obs, jax.random.PRNGKey(0))
  a2 = jax.jit(policy_fn)(params, obs, jax.random.PRNGKey(1))
  assert a1.shape == (spec.action_size,)
  np.testing.assert_array_equal(a1, a2)  # deterministic
  assert np.all(np.abs(np.asarray(a1)) <= 1.0)
  _, early_params, _ = load_policy(out, step="0.25")
  assert jax.tree.structure(early_params) == jax.tree.structure(params)


def test_wrong_env_is_refused(run):
  _, out = run
  with pytest.raises(
    ValueError, match="trained on causal_chain, not usable on causal_chain_nonlinear"
  ):
    load_policy(out, expect_spec=envs.spec("causal_chain_nonlinear", n_state=7))


def _loop_state(out, step):
  with np.load(out / "checkpoints" / f"{step:012d}" / train_loop.LOOP_STATE) as z:
    return [z[f"arr_{i}"] for i in range(len(z.files))]


def test_stopped_run_resumes_to_the_same_state(run, tmp_path):
  """Stopped after its first checkpoint (as if killed), then resumed: the final loop state (params,
  optimiser state, normaliser, env state, keys; SAC's replay buffer) equals the uninterrupted run's.
  The stopped run evaluates after every epoch, the uninterrupted one at its start and end only: the
  states are equal bit for bit, and so are the returns of the evaluations both ran."""
  algo, full = run
  out = tmp_path / "run"
  train_baseline(_config(algo, eval_every=1), out, stop_after=1)
  first = train_loop.resumable_steps(out / "checkpoints")
  assert len(first) == 1 and not (out / "run.json").exists()
  (out / "checkpoints" / f".tmp-{first[0] * 2:012d}-1" / f"{first[0] * 2:012d}").mkdir(
    parents=True
  )  # killed mid-write
  storage.append_jsonl(
    out / "metrics.jsonl", {"step": first[0] * 2}
  )  # logged after the checkpoint, before the kill
  with pytest.raises(FileExistsError, match="--resume"):
    train_baseline(_config(algo), out)
  resume(out)
  final = storage.read_json(full / "run.json")
  resumed = storage.read_json(out / "run.json")
  assert resumed["checkpoint_steps"] == final["checkpoint_steps"]
  assert [s for s, _ in resumed["eval_curve"]] == [
    r["step"] for r in storage.read_jsonl(out / "metrics.jsonl")
  ]  # every epoch evaluated
  every, ends = dict(resumed["eval_curve"]), dict(final["eval_curve"])
  assert set(ends) == {0, final["final_step"]}
  for step, ret in ends.items():
    assert every[step] == ret
  a, b = _loop_state(out, final["final_step"]), _loop_state(full, final["final_step"])
  assert len(a) == len(b)
  for x, y in zip(a, b):
    np.testing.assert_array_equal(x, y)
  _, p_resumed, _ = load_policy(out)
  _, p_full, _ = load_policy(full)
  jax.tree.map(np.testing.assert_array_equal, p_resumed, p_full)
  with pytest.raises(FileExistsError, match="finished run"):
    resume(out)


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_stacked_seeds_compute_what_each_seed_computes_alone(algo):
  """`stack_seeds`: its initial state is every seed's own, stacked (bit for bit); after the start and
  one epoch, every leaf of seed i's slice matches seed i's own program (up to float rounding: the
  batched matrix products sum in another order)."""
  small = (
    dict(num_envs=16, batch_size=8, num_minibatches=2, unroll_length=4)
    if algo == "ppo"
    else dict(num_envs=16, batch_size=32, grad_updates_per_step=2, min_replay_size=64)
  )
  kwargs = {
    **TrainConfig(env="causal_chain", algo=algo).brax_kwargs(),
    **small,
    "episode_length": 200,
    "num_evals": 2,
    "num_timesteps": 256 + small.get("min_replay_size", 0),
  }
  env = envs.make("causal_chain")
  programs = [train_loop.make_program(env, algo, {**kwargs, "seed": s}) for s in (3, 4)]
  stacked = train_loop.stack_seeds(programs)
  inits = [jax.device_get(p.init()) for p in programs]
  stacked_init = jax.device_get(stacked.init())
  for i, init in enumerate(inits):
    for a, b in zip(jax.tree.leaves(init), jax.tree.leaves(stacked_init), strict=True):
      np.testing.assert_array_equal(np.asarray(b)[i], np.asarray(a))
  batched = jax.device_get(stacked.epoch(stacked.start(stacked.init())))
  for i, program in enumerate(programs):
    alone = jax.device_get(program.epoch(program.start(program.init())))
    for a, b in zip(jax.tree.leaves(alone), jax.tree.leaves(batched), strict=True):
      np.testing.assert_allclose(np.asarray(b)[i], np.asarray(a), rtol=1e-4, atol=5e-5)
  with pytest.raises(ValueError, match="more than their seed"):
    train_loop.stack_seeds(
      [programs[0], train_loop.make_program(env, algo, {**kwargs, "learning_rate": 1e-2})]
    )


def _final_params(out):
  return load_policy(out)[1]


def test_seeds_trained_together_match_each_seed_trained_alone(ppo_run, tmp_path):
  """`train_seeds`: seeds 0 and 1 in one vmapped program. Seed 0's run directory matches the run of
  seed 0 trained alone (final params up to float rounding, the same checkpoints and evaluations),
  seed 1's holds seed 1 (other params), and each run.json names the seeds trained together. A run
  of seeds stopped after one epoch continues alone (`resume`) to the same params."""
  algo, alone = ppo_run
  outs = [tmp_path / "s0", tmp_path / "s1"]
  train_seeds(_config(algo), [0, 1], outs)
  ref = storage.read_json(alone / "run.json")
  runs = [storage.read_json(o / "run.json") for o in outs]
  assert [r["seed"] for r in runs] == [0, 1]
  assert [storage.read_json(o / "config.json")["train"]["seed"] for o in outs] == [0, 1]
  assert all(r["seeds_trained_together"] == [0, 1] for r in runs)
  assert runs[0]["checkpoint_steps"] == ref["checkpoint_steps"] == runs[1]["checkpoint_steps"]
  assert [s for s, _ in runs[0]["eval_curve"]] == [s for s, _ in ref["eval_curve"]]
  np.testing.assert_allclose(
    [r for _, r in runs[0]["eval_curve"]], [r for _, r in ref["eval_curve"]], rtol=1e-3
  )
  p_alone, p0, p1 = _final_params(alone), _final_params(outs[0]), _final_params(outs[1])
  close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4)  # noqa: E731
  jax.tree.map(close, p0, p_alone)
  assert any(
    not np.allclose(a, b, rtol=1e-2, atol=1e-3)
    for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p_alone))
  )
  assert len(storage.read_jsonl(outs[1] / "metrics.jsonl")) == len(
    storage.read_jsonl(alone / "metrics.jsonl")
  )

  stopped = [tmp_path / "stopped0", tmp_path / "stopped1"]
  train_seeds(_config(algo), [0, 1], stopped, stop_after=1)
  assert (
    not (stopped[0] / "run.json").exists()
    and len(train_loop.resumable_steps(stopped[0] / "checkpoints")) == 1
  )
  resume(stopped[0])
  jax.tree.map(close, _final_params(stopped[0]), p_alone)
  with pytest.raises(ValueError, match="two or more different seeds"):
    train_seeds(_config(algo), [3, 3], [tmp_path / "a", tmp_path / "b"])


def test_resume_needs_a_checkpoint(ppo_run, tmp_path):
  from c2net_jax.cli import app
  from c2net_jax.cli.common import run_app

  out = tmp_path / "run"
  train_baseline(_config("ppo"), out, stop_after=0)  # the initial evaluation only
  with pytest.raises(FileNotFoundError, match="stopped before its first checkpoint"):
    resume(out)
  assert run_app(app, ["train", "--resume", str(out)]) == 2
  assert run_app(app, ["train", "--resume", str(ppo_run[1])]) == 2  # finished
  assert run_app(app, ["train", "--resume", str(ppo_run[1]), "--env", "hopper"]) == 2
  assert run_app(app, ["train", "--resume", str(out), "--eval-every", "2"]) == 2
  assert run_app(app, ["train", "--env", "causal_chain", "--eval-every", "0"]) == 2


def test_train_table_reads_finished_runs(ppo_run, sac_run, tmp_path):
  """experiments/train_table.py (the GPU host's training table) over two finished runs, merged."""
  import subprocess
  import sys
  from pathlib import Path

  root = Path(__file__).resolve().parents[1]
  script = [sys.executable, str(root / "experiments" / "train_table.py")]
  for run_dir in (ppo_run[1], sac_run[1]):  # one call per run: rows accumulate across calls
    proc = subprocess.run(
      script + [str(run_dir), "--out", str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
  rows = {r["algo"]: r for r in storage.read_json(tmp_path / "train_table.json")["rows"]}
  assert set(rows) == {"ppo", "sac"}
  for algo, run_dir in (("ppo", ppo_run[1]), ("sac", sac_run[1])):
    run = storage.read_json(run_dir / "run.json")
    r = rows[algo]
    assert r["env"] == "causal_chain" and r["final_eval_return"] == pytest.approx(
      run["final_eval_return"]
    )
    assert (
      r["reference_return"] is None
      and r["within_15pct"] is None
      and r["forward_velocity_m_s"] is None
    )
    assert r["steady_env_steps_per_s"] > 0 and r["final_step"] == run["final_step"]
    assert r["packages"] == run["packages"] and r["packages"]["brax"]
  assert (tmp_path / "train_table.md").read_text().count("| causal_chain |") == 2
  proc = subprocess.run(
    script + [str(tmp_path), "--out", str(tmp_path)], capture_output=True, text=True
  )
  assert (
    proc.returncode == 1 and "not a finished run" in proc.stderr and "Traceback" not in proc.stderr
  )


# Our loop vs Brax's own train, same seed and kwargs: equal up to float rounding (different XLA
# programs: jit on one device vs pmap). Measured on causal_chain (max |diff| / max |param|): PPO
# 4e-7 after 3 epochs (60k steps), eval returns 3e-7 relative; SAC 2e-8 after 18 gradient steps with
# identical eval returns. SAC's differences grow smoothly with training (5e-8 after 100 steps, 7e-7
# after 145, 2e-4 after 200, 3e-3 after 690), so SAC is compared over a few gradient steps only.
PARAM_RTOL, PARAM_ATOL, RETURN_RTOL = 1e-4, 1e-5, 1e-4
SAC_GRAD_STEPS = 18


def _brax_train(algo: str, kwargs: dict):
  """Brax's own `train` on causal_chain: (final params, [(step, eval return), ...])."""
  from c2net_jax import compat

  compat.install()  # Brax 0.14.2's trainers call jax.device_put_replicated
  if algo == "ppo":
    from brax.training.agents.ppo.train import train
  else:
    from brax.training.agents.sac.train import train
  curve = []
  _, params, _ = train(
    envs.make("causal_chain"),
    **kwargs,
    progress_fn=lambda step, m: curve.append((int(step), float(m["eval/episode_reward"]))),
  )
  return params, curve


def _assert_params_close(algo: str, ours, theirs) -> None:
  assert jax.tree.structure(ours) == jax.tree.structure(theirs)
  worst = 0.0  # the largest |ours - theirs| / (atol + rtol |theirs|); <= 1 passes
  for x, y in zip(jax.tree.leaves(ours), jax.tree.leaves(theirs)):
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    worst = max(
      worst, float(np.max(np.abs(x - y) / (PARAM_ATOL + PARAM_RTOL * np.abs(y)), initial=0.0))
    )
  print(
    f"{algo}: params vs Brax use {worst:.3g} of the tolerance (rtol {PARAM_RTOL}, atol {PARAM_ATOL})"
  )
  assert worst <= 1.0


def _assert_curves_close(algo: str, ours, theirs) -> None:
  """Our evaluations (step 0, the last, and those in between that ran) against Brax's at the same
  steps: Brax evaluates after every epoch."""
  theirs = dict(theirs)
  steps = [s for s, _ in ours]
  assert steps[0] == 0 and steps[-1] == max(theirs) and set(steps) <= set(theirs)
  a, b = np.array([r for _, r in ours]), np.array([theirs[s] for s, _ in ours])
  print(f"{algo}: eval returns {a.round(3).tolist()} (ours) vs {b.round(3).tolist()} (Brax)")
  np.testing.assert_allclose(a, b, rtol=RETURN_RTOL, atol=1e-3)


def test_ppo_matches_brax_train(ppo_run):
  """The fixture's run (60k steps, 3 epochs) against `brax.training.agents.ppo.train.train`."""
  _, out = ppo_run
  params, curve = _brax_train("ppo", storage.read_json(out / "config.json")["brax_kwargs"])
  _, ours, _ = load_policy(out)
  _assert_params_close("ppo", tuple(ours), params)  # orbax restores the params tuple as a list
  _assert_curves_close("ppo", storage.read_json(out / "run.json")["eval_curve"], curve)


def test_sac_matches_brax_train():
  """SAC over a few gradient steps after the replay prefill, against `brax...sac.train.train`."""
  kwargs = TrainConfig(env="causal_chain", algo="sac", num_evals=2).brax_kwargs()
  kwargs["num_timesteps"] = kwargs["min_replay_size"] + SAC_GRAD_STEPS * kwargs["num_envs"]
  program = train_loop.make_program(envs.make("causal_chain"), "sac", kwargs)
  curve = []
  state = train_loop.run(
    program, on_eval=lambda step, m: curve.append((step, float(m["eval/episode_reward"])))
  )
  assert int(state.training_state.gradient_steps) == SAC_GRAD_STEPS
  params, brax_curve = _brax_train("sac", kwargs)
  _assert_params_close("sac", jax.device_get(program.policy_params(state.training_state)), params)
  _assert_curves_close("sac", curve, brax_curve)


# Hopper smoke: the smallest budgets that improved the eval return over step 0 for seeds
# 0, 1 and 2 by a margin (measured with 16 eval envs: PPO 26/15/21 -> 81/91/87 at 20k steps, 10k
# gained only +10 for seed 1; SAC 33/13/7 -> 159/167/110 at 16k steps, 12k gained only +36 for seed 1).
# Marked slow: on the shared 2-core CPU both take 7.4 min with a cold compilation cache (1.9 min warm).
HOPPER_SMOKE = {"ppo": 20_480, "sac": 16_384}


@pytest.mark.slow
@pytest.mark.mjx
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_hopper_smoke_improves(algo, tmp_path):
  """PPO and SAC on MJX Hopper run end to end and beat the untrained policy's eval return."""
  config = TrainConfig(
    env="hopper",
    algo=algo,
    num_evals=2,
    overrides={"num_timesteps": HOPPER_SMOKE[algo], "num_eval_envs": 16},
  )
  out = train_baseline(config, tmp_path / "run")
  r = storage.read_json(out / "run.json")
  (_, first), (step, last) = r["eval_curve"]
  print(f"hopper {algo}: eval return {first:.1f} at step 0 -> {last:.1f} at step {step}")
  assert step >= HOPPER_SMOKE[algo] and r["checkpoint_steps"] == [step]
  assert last > first + 20, f"hopper {algo}: eval return {first:.1f} -> {last:.1f}"
  load_policy(out, expect_spec=envs.spec("hopper"))


def test_azureloong_presets_and_missing_presets():
  """AzureLoong envs have PPO smoke and paper presets; a preset that does not exist is an error."""
  for env in ("azureloong_forward", "azureloong_stepping", "azureloong_team"):
    for preset in ("smoke", "paper"):
      kwargs = TrainConfig(env=env, preset=preset).brax_kwargs()
      c = train_loop.make_config("ppo", {"episode_length": 1000, **kwargs})
      assert c.batch_size * c.num_minibatches == c.num_envs  # one unroll per env per update
      assert (c.discounting, c.gae_lambda, c.unroll_length) == (0.98, 0.95, 24)
      assert c.policy_hidden_layer_sizes == c.value_hidden_layer_sizes == (256, 256, 256)
      if preset == "paper":
        assert c.num_envs == 4096 and 100e6 <= c.num_timesteps <= 200e6
  assert (
    TrainConfig(env="causal_chain_nonlinear", algo="sac").brax_kwargs()["num_timesteps"] == 20_000
  )
  with pytest.raises(
    ValueError, match="no 'smoke' preset for azureloong_forward with sac; .*ppo/paper, ppo/smoke"
  ):
    TrainConfig(env="azureloong_forward", algo="sac").brax_kwargs()
  with pytest.raises(ValueError, match="no 'paper' preset for causal_chain_nonlinear with ppo"):
    TrainConfig(env="causal_chain_nonlinear", preset="paper").brax_kwargs()


def test_bad_train_config():
  with pytest.raises(ValueError, match="unknown algo"):
    TrainConfig(env="hopper", algo="dqn")
  for bad in (0, 1.5, True):
    with pytest.raises(ValueError, match="eval_every must be an integer >= 1"):
      TrainConfig(env="hopper", eval_every=bad)
  presets = ("smoke", "sb3", "paper")
  assert [TrainConfig(env="hopper", preset=p).eval_every for p in presets] == [10, 1, 2]
  with pytest.raises(ValueError, match="unknown ppo option"):
    TrainConfig(env="hopper", overrides={"learning_rat": 1e-3}).brax_kwargs()
  # hopper's sb3 preset acts with the zoo's policy; switching it back to Brax's names what else to set.
  back = {"distribution_type": "tanh_normal"}
  with pytest.raises(ValueError, match="leave them at noise_std_type=scalar init_noise_std=1.0"):
    train_loop.make_config(
      "ppo", TrainConfig(env="hopper", preset="sb3", overrides=back).brax_kwargs()
    )
  back.update(noise_std_type="scalar", init_noise_std=1.0)
  c = train_loop.make_config(
    "ppo", TrainConfig(env="hopper", preset="sb3", overrides=back).brax_kwargs()
  )
  assert (c.activation, c.distribution_type) == ("relu", "tanh_normal")


def test_resume_passes_over_a_damaged_newest_checkpoint(ppo_run, tmp_path, capsys):
  """The newest checkpoint's loop state truncated (a disk that filled up): resume says so, goes on
  from the one before and ends with the uninterrupted run's exact final state."""
  _, full = ppo_run
  out = tmp_path / "run"
  train_baseline(_config("ppo"), out, stop_after=2)
  steps = train_loop.resumable_steps(out / "checkpoints")
  assert len(steps) == 2
  damaged = out / "checkpoints" / f"{steps[-1]:012d}" / train_loop.LOOP_STATE
  damaged.write_bytes(damaged.read_bytes()[:100])
  resume(out)
  assert "resuming from the checkpoint before it" in capsys.readouterr().err
  final = storage.read_json(full / "run.json")["final_step"]
  for a, b in zip(_loop_state(out, final), _loop_state(full, final)):
    np.testing.assert_array_equal(a, b)


def test_a_new_run_dir_check_tolerates_writes_in_flight_and_refuses_a_writer(tmp_path):
  """The check `c2net train` makes before any work: an atomic write's temporary file (a run that
  is starting, or was killed while writing) is no foreign file; a directory another process is
  training into is refused as such, whatever it holds so far; a foreign file is refused."""
  from c2net_jax.training.train import check_new_run_dir

  out = tmp_path / "run"
  storage.write_json(out / "config.json", {})
  (out / ".spec.json.k3j2_x.tmp").write_text("{")
  check_new_run_dir(out)
  with storage.locked(out, "training run"):
    pass  # released: a lock held only while a process lives
  check_new_run_dir(out)
  import threading

  held, release = threading.Event(), threading.Event()

  def train_elsewhere():
    with storage.locked(out, "training run"):
      held.set()
      release.wait(30)

  t = threading.Thread(target=train_elsewhere)
  t.start()
  held.wait()
  try:
    with pytest.raises(storage.LockedError, match="another training run is writing"):
      check_new_run_dir(out)
  finally:
    release.set()
    t.join()
  (out / "notes.txt").write_text("mine")
  with pytest.raises(FileExistsError, match=r"did not write \(notes.txt\)"):
    check_new_run_dir(out)


def test_two_trainings_into_one_directory_run_once(tmp_path):
  """Two `c2net train` processes started together on one --out: exactly one trains, the other is
  refused in one line (exit 2) and the run's metrics are one run's."""
  import subprocess
  import sys

  out = tmp_path / "run"
  cmd = [sys.executable, "-m", "c2net_jax.cli", "train", "--env", "causal_chain", "--out", str(out)]
  cmd += ["num_timesteps=20000"]
  procs = [
    subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for _ in "ab"
  ]
  results = [(p.wait(timeout=900), p.stderr.read()) for p in procs]
  codes = sorted(rc for rc, _ in results)
  assert codes == [0, 2], results
  (err,) = [e for rc, e in results if rc == 2]
  line = err.strip().splitlines()[-1]
  assert line.startswith("c2net: error: ") and (
    "another training run is writing" in line or "already holds a finished run" in line
  ), err
  steps = [m["step"] for m in storage.read_jsonl(out / "metrics.jsonl")]
  assert steps == sorted(set(steps))  # no interleaved second run


def test_ppo_network_options_start_at_their_std_and_survive_a_checkpoint(tmp_path):
  """Brax's network options reach its networks: a `normal` policy with a log-parametrised std starts
  at exactly `init_noise_std` in every state (Stable-Baselines3's exp(-2)), a checkpoint rebuilds
  the same network (ReLU, not Brax's swish) with the same actions, and the loaded policy clips the
  unsquashed Gaussian's actions to [-1, 1]. The defaults are Brax's, and options that a tanh_normal
  policy would ignore are refused."""
  from c2net_jax.training import policy

  env = envs.make("causal_chain")
  kwargs = dict(num_timesteps=1000, episode_length=10, num_envs=4, batch_size=4, num_minibatches=2)
  keys = train_loop.make_program(env, "ppo", kwargs).network_config().network_factory_kwargs
  assert keys["activation"] is flax.linen.swish and keys["distribution_type"] == "tanh_normal"
  assert keys["noise_std_type"] == "scalar" and keys["init_noise_std"] == 1.0
  with pytest.raises(ValueError, match="apply only with distribution_type normal"):
    train_loop.make_config("ppo", {**kwargs, "init_noise_std": 0.5})
  sb3 = dict(activation="relu", distribution_type="normal", noise_std_type="log")
  program = train_loop.make_program(env, "ppo", {**kwargs, **sb3, "init_noise_std": np.exp(-2.0)})
  state = program.init()
  params = program.policy_params(state.training_state)
  obs = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (64, env.observation_size))
  net = program.network_factory(env.observation_size, env.action_size).policy_network
  loc, std = net.apply(params[0], params[1], obs)
  np.testing.assert_allclose(np.asarray(std), np.exp(-2.0), rtol=1e-6)
  path = train_loop.save_checkpoint(tmp_path / "checkpoints", 0, program, state)
  saved = storage.read_json(path / "ppo_network_config.json")["network_factory_kwargs"]
  assert saved["activation"] == "relu" and saved["distribution_type"] == "normal"
  rebuilt = policy.network_from_checkpoint(path, "ppo", env.spec)
  np.testing.assert_array_equal(
    np.asarray(rebuilt.policy_network.apply(params[0], params[1], obs)[0]), np.asarray(loc)
  )
  make = policy.network_factory("ppo")[1]
  for deterministic in (True, False):
    key = jax.random.PRNGKey(2)
    ours = program.make_policy(params, deterministic=deterministic)(obs, key)[0]
    again = make(rebuilt)(params, deterministic=deterministic)(obs, key)[0]
    np.testing.assert_array_equal(np.asarray(ours), np.asarray(again))
  storage.write_json(tmp_path / "spec.json", env.spec.to_dict())
  storage.write_json(tmp_path / "config.json", {"train": {"algo": "ppo"}})
  fn, loaded, _ = load_policy(tmp_path, 0)
  big = fn(loaded, 1e3 * obs, jax.random.PRNGKey(0))
  assert float(jnp.max(jnp.abs(big))) <= 1.0
  # The unsquashed mean leaves [-1, 1]; the loaded policy clips it.
  raw = make(rebuilt)(loaded, deterministic=True)(1e3 * obs, jax.random.PRNGKey(0))[0]
  assert float(jnp.max(jnp.abs(raw))) > 1.0
