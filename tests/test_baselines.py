"""Compact baselines (`c2net export`): what they keep, that they load and score as the run did, that the
pipeline corrects one without training, and the `sb3` presets they are trained with."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import envs
from c2net_jax.training import export as baseline, loop as train_loop
from c2net_jax import storage
from c2net_jax.pipeline import PipelineConfig, run_pipeline
from c2net_jax.training.policy import load_policy
from c2net_jax.training.train import PRESETS, TrainConfig, train_baseline
from c2net_jax.evaluate import replication
from helpers import PIPELINE_STAGES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
  root = tmp_path_factory.mktemp("baseline")
  config = TrainConfig(
    env="causal_chain",
    algo="ppo",
    num_evals=5,
    final_eval_episodes=8,
    overrides={"num_timesteps": 20_000},
  )
  run = train_baseline(config, root / "run")
  return run, baseline.export_baseline(run, root / "base", final_episodes=8, reference_episodes=4)


def test_train_records_the_final_deterministic_return(exported):
  run, _ = exported
  final = storage.read_json(run / "run.json")["final_return"]
  assert (
    final["episodes"] == 8
    and final["policy_mode"] == "deterministic"
    and len(final["returns"]) == 8
  )
  assert final["num_steps"] == envs.spec("causal_chain").episode_length
  np.testing.assert_allclose(np.mean(final["returns"]), final["return_mean"], rtol=1e-6)


def test_export_keeps_snapshots_and_final_params_only(exported):
  run, base = exported
  r = storage.read_json(run / "run.json")
  kept = sorted({r["final_step"], *r["snapshots"].values()})
  assert sorted(int(p.name) for p in (base / "checkpoints").iterdir()) == kept
  assert not list(base.rglob("loop_state.*")) and list(run.rglob("loop_state.npz"))
  assert not list(base.rglob("commit_success.txt"))  # orbax's marker holds a machine's path
  assert storage.read_json(base / "run.json")["checkpoint_steps"] == kept
  info = baseline.read_baseline(base)
  assert (info["env"], info["algo"], info["final_step"]) == ("causal_chain", "ppo", r["final_step"])
  # The run's own 8-episode final return is kept; the reference return is measured on the export.
  assert info["final_return"]["return_mean"] == r["final_return"]["return_mean"]
  assert info["reference_return"]["episodes"] == 4
  # The exported params are the run's normaliser and policy (not its value network), at every kept step.
  for step in kept:
    _, ours, _ = load_policy(base, step)
    _, theirs, _ = load_policy(run, step)
    assert len(theirs) == 3 and len(ours) == 2
    jax.tree.map(np.testing.assert_array_equal, ours, theirs[:2])


def test_reference_return_is_reproduced(exported):
  _, base = exported
  recorded, again = baseline.check_reference(base)
  assert again["returns"] == recorded["returns"]


def test_an_export_exports_again(exported, tmp_path):
  """Exporting a compact baseline again (say, where gymnasium is installed, for a policy exported on a
  host without it) keeps its params and recorded final return and measures the reference again."""
  _, base = exported
  again = baseline.export_baseline(base, tmp_path / "again", final_episodes=8, reference_episodes=4)
  first, second = baseline.read_baseline(base), baseline.read_baseline(again)
  assert second["final_return"] == first["final_return"]
  assert second["reference_return"]["returns"] == first["reference_return"]["returns"]
  assert sorted(p.name for p in (again / "checkpoints").iterdir()) == sorted(
    p.name for p in (base / "checkpoints").iterdir()
  )
  for step in storage.read_json(base / "run.json")["checkpoint_steps"]:
    jax.tree.map(
      np.testing.assert_array_equal, load_policy(again, step)[1], load_policy(base, step)[1]
    )


def test_export_refusals(exported, tmp_path):
  run, base = exported
  with pytest.raises(FileExistsError, match="already exists"):
    baseline.export_baseline(run, base)
  with pytest.raises(FileNotFoundError, match="not a finished c2net train run"):
    baseline.export_baseline(tmp_path, tmp_path / "out")
  with pytest.raises(FileNotFoundError, match="not a compact baseline"):
    baseline.read_baseline(run)


def test_pipeline_corrects_a_given_policy_without_training(exported, tmp_path):
  _, base = exported
  small = {
    "collect.num_transitions": 2048,
    "ncm.epochs": 2,
    "ncm.hidden": 8,
    "eval.num_envs": 8,
    "eval.num_steps": 50,
    "sweep.lams": (0.5,),
    "sweep.taus": (1.0,),
  }
  events = []
  summary = run_pipeline(
    PipelineConfig.for_preset("causal_chain", "ppo", "smoke", policy=str(base), **small),
    tmp_path / "pipe",
    progress_fn=lambda stage, event, info: events.append((stage, event)),
  )
  train_dir = next((tmp_path / "pipe" / "stages").glob("train-*"))
  assert not (train_dir / "run").exists()  # nothing was trained
  assert storage.read_json(train_dir / "done.json")["policy"] == str(base)
  assert (
    summary["baseline_final_return"] == baseline.read_baseline(base)["final_return"]["return_mean"]
  )
  assert [s for s, e in events if e == "done"] == PIPELINE_STAGES
  with pytest.raises(ValueError, match="holds a causal_chain/ppo policy, not causal_chain/sac"):
    PipelineConfig.for_preset("causal_chain", "sac", "smoke", policy=str(base))
  # The reproduction table's row is that summary's, with the verdict its rule gives.
  import paper_table

  # Two training seeds of this baseline, as seed_replication.py tabulates them.
  seeds = [
    {"seed": k, "chosen_change": d, "chosen_pct": d / 10, "helped": d > 0}
    | {"chosen_on_validation": True, "causal_minus_control": {"negated": d / 2}}
    for k, d in ((0, 4.0), (1, 6.0))
  ]
  seeds_dir = tmp_path / "seeds"
  storage.write_json(
    seeds_dir / "causal_chain-ppo-smoke" / "seeds.json",
    {"rows": seeds, "summary": replication.summarize(seeds)},
  )
  # The same run under the `gain` weighting: the same policy on the same episodes.
  import weighting_sweeps

  weighting_sweeps.main([str(tmp_path / "pipe"), "--weightings", "gain"])
  gain = storage.read_json(tmp_path / "pipe" / "weightings" / "gain" / "sweep.json")
  assert gain["config"]["weighting"] == "gain" and gain["config"]["num_steps"] == 50
  assert gain["heldout"]["return"]["baseline_mean"] == summary["heldout"]["return"]["baseline_mean"]
  with pytest.raises(SystemExit) as e:
    weighting_sweeps.main([str(tmp_path / "pipe"), "--weightings", "gian"])
  assert e.value.code == 2
  # Its placebo controls swept afterwards, at other paired episodes per arm, in resumable arm groups.
  weighting_sweeps.main([str(tmp_path / "pipe"), "--controls", "--envs", "4", "--arm-chunk", "5"])
  assert (tmp_path / "pipe" / "controls" / "sweep.json").is_file()
  assert not (tmp_path / "pipe" / "controls" / "arms").exists()
  with pytest.raises(SystemExit):
    weighting_sweeps.main([str(tmp_path / "pipe"), "--controls", "--arm-chunk", "0"])
  paper_table.main(
    [str(tmp_path / "pipe"), "--out", str(tmp_path / "paper"), "--seeds-dir", str(seeds_dir)]
  )
  (r,) = storage.read_json(tmp_path / "paper" / "table.json")["rows"]
  assert r["controls"]["episodes"] == 4 and r["controls"]["sweep"].endswith("controls/sweep.json")
  assert list(r["weightings"]) == ["effect", "gain"]
  assert r["weightings"]["gain"]["heldout"] == gain["heldout"]["return"]
  assert "| causal_chain | ppo | smoke | gain | " in (tmp_path / "paper" / "README.md").read_text()
  assert r["seeds"]["seeds"] == [0, 1] and r["seeds"]["change"]["mean"] == 5.0
  assert (
    "| causal_chain | ppo | smoke | 2 | +5.0 [" in (tmp_path / "paper" / "README.md").read_text()
  )
  assert (
    r["heldout"] == summary["heldout"]["return"]
    and r["baseline_return"] == summary["baseline_final_return"]
  )
  lo, hi = r["heldout"]["diff_ci"]
  helps = summary["chosen"]["correction_helps_on_validation"]
  assert r["verdict"] == (
    "not deployed"
    if not helps
    else "confirmed"
    if lo > 0
    else "reversed"
    if hi < 0
    else "not confirmed"
  )
  assert "| causal_chain | ppo |" in (tmp_path / "paper" / "README.md").read_text()
  # The baseline trained 20k of its preset's 100k env steps, and the table says so.
  assert (r["num_timesteps"], r["preset_num_timesteps"]) == (20_000, 100_000)
  assert (
    "- causal_chain/ppo/smoke: trained 20,000 env steps, fewer than the `smoke` preset's 100,000."
    in (tmp_path / "paper" / "README.md").read_text()
  )


@pytest.mark.parametrize("env", ["hopper", "walker2d", "humanoid"])
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_sb3_presets(env, algo):
  """The `sb3` presets build; SAC keeps the zoo's one gradient step per env step, batch 256 and 1M buffer."""
  kwargs = TrainConfig(env=env, algo=algo, preset="sb3").brax_kwargs()
  c = train_loop.make_config(algo, kwargs)
  assert c.num_eval_envs == 16 and c.episode_length == 1000
  if algo == "sac":
    assert (
      c.grad_updates_per_step == c.num_envs
      and c.batch_size == 256
      and c.max_replay_size == 1_000_000
    )
    assert c.min_replay_size == 10_000 and c.learning_rate == 3e-4 and c.discounting == 0.99
    assert c.num_timesteps == (2_000_000 if env == "humanoid" else 1_000_000)
  else:
    assert c.policy_hidden_layer_sizes == c.value_hidden_layer_sizes == (256, 256)
    assert c.num_timesteps <= 20_000_000
  assert (env, algo, "sb3") in PRESETS


# The headline hopper baselines (not the further training seeds `<name>-s<seed>`, to keep CI short).
COMMITTED = sorted(
  p
  for p in (Path(__file__).resolve().parents[1] / "experiments" / "results" / "baselines").glob(
    "hopper-*"
  )
  if not re.search(r"-s\d+$", p.name)
)


# Tolerances for returns recorded on another machine (what they rest on: the test's docstring).
EPISODE_RTOL, MEAN_RTOL = 1e-2, 1.5e-3


@pytest.mark.mjx
@pytest.mark.crossmachine
@pytest.mark.parametrize(
  "path",
  # PPO's runs by default; each further policy network is another 1000-step MJX program to compile.
  [pytest.param(p, marks=[] if "-ppo-" in p.name else pytest.mark.slow) for p in COMMITTED],
  ids=[p.name for p in COMMITTED],
)
def test_committed_hopper_baseline_reproduces_its_return(path):
  """A committed hopper policy, loaded on the CPU, gives its recorded reference return (16 episodes,
  the same seed) again, within a tolerance: the return was recorded on another machine, and XLA:CPU
  compiles for the host's instruction set, so another CPU rounds differently. Under AVX-512, AVX2,
  AVX and SSE4.2 (`--xla_cpu_max_isa`) on one AMD EPYC, and on the recording machine, episodes
  differed by up to 0.16 % (PPO) and 0.30 % (SAC), means by up to 0.027 % and 0.047 %
  (`benchmarks/results/cross_isa_cpu.json`); the tolerances are about 3x those. A bitwise check
  belongs on one machine (`test_reference_return_is_reproduced`)."""
  recorded, again = baseline.check_reference(path)
  assert recorded["episodes"] == again["episodes"] == 16
  print(f"{path.name}: recorded {recorded['return_mean']:.4f}, measured {again['return_mean']:.4f}")
  np.testing.assert_allclose(again["returns"], recorded["returns"], rtol=EPISODE_RTOL)
  np.testing.assert_allclose(again["return_mean"], recorded["return_mean"], rtol=MEAN_RTOL)


def test_constraints_pin_the_committed_baselines_packages():
  """constraints.txt (the README's install) pins every package at the version the committed hopper
  baselines trained on the CPU, which the test above reproduces, were made with; one trained on a GPU
  host (its own JAX, from wheels) was made within pyproject.toml's supported ranges."""
  import tomllib

  from packaging.requirements import Requirement

  root = Path(__file__).resolve().parents[1]
  text = (root / "constraints.txt").read_text()
  pins = dict(
    line.split("==", 1) for line in text.splitlines() if line and not line.startswith("#")
  )
  pins = {re.sub(r"[-_.]+", "-", k).lower(): v for k, v in pins.items()}
  deps = tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"]
  ranges = {r.name: r.specifier for r in map(Requirement, deps)}
  ranges["jaxlib"] = ranges["jax"]  # jax's own release
  for path in COMMITTED:
    made = baseline.read_baseline(path)
    packages = {k: v for k, v in made["packages"].items() if k != "python"}
    for name, version in packages.items():
      if made.get("train_device", "cpu") == "cpu":
        assert pins.get(name) == version, (path.name, name, version, pins.get(name))
      elif name in ranges:
        assert ranges[name].contains(version, prereleases=True), (path.name, name, version)
