"""Every artifact records the env it belongs to (`EnvSpec.fingerprint`), and every command that
combines artifacts refuses a pair of two envs in one line naming the file that does not fit.

causal_chain and causal_chain_nonlinear have the same variable names, so only the fingerprint tells
their artifacts apart. Artifacts written before fingerprints existed still load and combine (the
variable-name checks apply to them)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import envs
from c2net_jax import artifact, identity, storage
from c2net_jax.cli import app
from c2net_jax.cli.common import run_app
from envs.spec import EnvSpec

LINEAR, NONLINEAR = "causal_chain", "causal_chain_nonlinear"
EVAL = ["--envs", "4", "--steps", "20"]


def _ok(argv: list[str]) -> None:
  assert run_app(app, argv) == 0, argv


def _refused(argv: list[str], capsys, *names: str) -> str:
  """Runs `argv`, asserts exit 2 and one `c2net: error:` line naming each of `names`."""
  capsys.readouterr()
  assert run_app(app, argv) == 2, argv
  err = capsys.readouterr().err.strip()
  assert err.startswith("c2net: error: ") and len(err.splitlines()) == 1, err
  for name in names:
    assert name in err, (name, err)
  return err


@pytest.fixture(scope="module")
def made(tmp_path_factory, write_untrained_run):
  """For each chain env, through the CLI: transitions, graph, NCM, weight head and an (untrained)
  policy run with its run.json."""
  root = tmp_path_factory.mktemp("identity")
  out = {}
  for env in (LINEAR, NONLINEAR):
    d = root / env
    data = d / "transitions.npz"
    _ok(
      ["collect", "--policy", "random", "--env", env, "--transitions", "2048", "--envs", "16"]
      + ["--out", str(data)]
    )
    _ok(["discover", "--data", str(data), "--out", str(d)])
    _ok(
      ["fit", "--data", str(data), "--graph", str(d / "graph.json"), "--epochs", "2"]
      + ["--hidden", "8", "--out", str(d / "fit")]
    )
    ncm = d / "fit" / "gnn"
    _ok(
      ["distil", "--ncm", str(ncm), "--data", str(data), "--hidden", "8", "--steps", "20"]
      + ["--states", "256", "--out", str(d / "head")]
    )
    run = write_untrained_run(env, "ppo", d / "run")
    storage.write_json(run / "run.json", {"env": env, "algo": "ppo", "final_step": 0})
    out[env] = {
      "data": data,
      "graph": d / "graph.json",
      "ncm": ncm,
      "head": d / "head",
      "policy": run,
    }
  return root, out


KINDS = {"transitions.npz": "transitions", "graph.json": "causal_graph", "ncm.npz": "ncm"}
KINDS["head.npz"] = "weight_head"


def _strip(path: Path) -> Path:
  """Rewrites the artifact at `path` as the code before fingerprints wrote it: no top-level env or
  spec_fingerprint, and no fingerprint in the nested meta (the env's name stays where it was)."""
  arrays, meta = artifact.load(path)

  def drop(m):
    if isinstance(m, dict):
      m.pop(identity.FINGERPRINT, None)
      for v in m.values():
        drop(v)

  meta.pop(identity.ENV, None)
  drop(meta)
  artifact.save(path, artifact.nested(arrays), meta, kind=KINDS[path.name])
  return path


def _old_copy(src: Path, dst: Path) -> Path:
  """A copy of artifact file or directory `src` at `dst`, rewritten by `_strip`."""
  if src.is_dir():
    shutil.copytree(src, dst)
    for f in dst.glob("*.npz"):
      _strip(f)
  else:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
    _strip(dst)
  return dst


# --- the fingerprint ---


def test_fingerprint_is_stable_and_tells_envs_and_options_apart():
  hopper, gym_hopper = envs.spec("hopper"), envs.spec("hopper", model="gymnasium")
  assert hopper.name == gym_hopper.name and hopper.state_names == gym_hopper.state_names
  assert hopper.fingerprint() != gym_hopper.fingerprint()
  assert envs.make("hopper").spec.fingerprint() == hopper.fingerprint()  # two builds
  assert envs.make(LINEAR).spec.fingerprint() == envs.make(LINEAR).spec.fingerprint()
  assert envs.spec(LINEAR).fingerprint() != envs.spec(NONLINEAR).fingerprint()
  assert envs.spec(LINEAR).input_names == envs.spec(NONLINEAR).input_names
  for spec in (hopper, gym_hopper, envs.spec(LINEAR)):  # a JSON round trip (inf, tuples) keeps it
    again = EnvSpec.from_dict(json.loads(json.dumps(storage.jsonable(spec.to_dict()))))
    assert again.fingerprint() == spec.fingerprint()
    assert len(spec.fingerprint()) == 12 and int(spec.fingerprint(), 16) >= 0


def test_every_artifact_records_its_env(made, tmp_path):
  from c2net_jax.data import Transitions
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.ncm.evaluation import LinearSCM, significant_scm

  _, out = made
  for env, files in out.items():
    want = {"env": env, "spec_fingerprint": envs.spec(env).fingerprint()}
    scm = significant_scm(FittedNCM.load(files["ncm"]), Transitions.load(files["data"]))
    scm_path = scm.save(tmp_path / f"{env}-scm.npz")
    assert LinearSCM.load(scm_path).identity == want
    for path in (
      files["data"],
      files["graph"],
      files["ncm"] / "ncm.npz",
      files["head"] / "head.npz",
      scm_path,
    ):
      _, meta = artifact.load(path)
      assert {k: meta.get(k) for k in want} == want, path


# --- each combination refuses the other env's file ---


def test_fit_refuses_a_graph_of_another_env(made, capsys, tmp_path):
  from c2net_jax.data import Transitions
  from c2net_jax.graph import CausalGraph
  from c2net_jax.ncm import check_compatible

  _, out = made
  graph = out[NONLINEAR]["graph"]
  argv = ["fit", "--data", str(out[LINEAR]["data"]), "--graph", str(graph), "--epochs", "2"]
  err = _refused(argv + ["--hidden", "8", "--out", str(tmp_path / "fit")], capsys, str(graph))
  assert NONLINEAR in err and "--data" in err
  assert not (tmp_path / "fit").exists()
  with pytest.raises(ValueError, match="causal graph belongs to causal_chain_nonlinear"):
    check_compatible(Transitions.load(out[LINEAR]["data"]), CausalGraph.load(graph))


def test_distil_refuses_data_of_another_env(made, capsys, tmp_path):
  _, out = made
  data = out[NONLINEAR]["data"]
  argv = ["distil", "--ncm", str(out[LINEAR]["ncm"]), "--data", str(data), "--steps", "20"]
  _refused(argv + ["--out", str(tmp_path / "head")], capsys, f"--data {data}", NONLINEAR)


@pytest.mark.parametrize("command", ["evaluate", "sweep"])
def test_evaluate_and_sweep_refuse_an_ncm_of_another_env(made, capsys, tmp_path, command):
  _, out = made
  ncm = out[NONLINEAR]["ncm"]
  argv = [command, "--policy", str(out[LINEAR]["policy"]), "--ncm", str(ncm), *EVAL]
  err = _refused(argv + ["--out", str(tmp_path / "x")], capsys, f"--ncm {ncm}", NONLINEAR)
  assert "--policy" in err and LINEAR in err


def test_evaluate_refuses_a_head_or_data_of_another_env(made, capsys, tmp_path):
  _, out = made
  base = ["evaluate", "--policy", str(out[LINEAR]["policy"]), "--ncm", str(out[LINEAR]["ncm"])]
  base += [*EVAL, "--out", str(tmp_path / "x")]
  head, data = out[NONLINEAR]["head"], out[NONLINEAR]["data"]
  _refused(base + ["--mode", "state", "--head", str(head)], capsys, f"--head {head}", NONLINEAR)
  _refused(base + ["--data", str(data)], capsys, f"--data {data}", NONLINEAR)


def test_evaluate_and_sweep_pass_on_a_matching_set(made, tmp_path, capsys):
  _, out = made
  f = out[LINEAR]
  common = ["--policy", str(f["policy"]), "--ncm", str(f["ncm"]), "--data", str(f["data"]), *EVAL]
  state = ["--mode", "state", "--head", str(f["head"])]
  _ok(["evaluate", *common, *state, "--out", str(tmp_path / "eval")])
  assert (tmp_path / "eval" / "evaluation.json").is_file()
  capsys.readouterr()
  _ok(["sweep", *common, "--lambdas", "0.5", "--taus", "1", "--out", str(tmp_path / "sweep")])
  # One progress line on stderr as each seed set ends (2 arms: lambda = 0 and the grid's one).
  progress = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[sweep]")]
  assert [ln.split(":")[0] for ln in progress] == [
    "[sweep] validation seeds done",
    "[sweep] held-out seeds done",
  ]
  assert all(" 2 arms, compile " in ln for ln in progress)
  sweep = storage.read_json(tmp_path / "sweep" / "sweep.json")
  assert sweep["env"] == LINEAR and sweep["spec_fingerprint"] == envs.spec(LINEAR).fingerprint()


def _means(sweep: dict) -> list[float]:
  return [v for g in sweep["grid"] for v in (g["val_mean"], g["heldout_mean"])]


def test_sweep_in_arm_groups_resumes_after_a_kill(made, tmp_path):
  """`c2net sweep --arm-chunk 1`: the result of one call (to float rounding), nothing left under
  OUT/arms/; killed after its validation seeds, the same command again reads those groups and runs
  only the held-out ones. (Tested here for the fixture's policy and NCM.)"""
  from c2net_jax.evaluate import sweep_dir
  from c2net_jax.evaluate.rollout import EvalConfig
  from c2net_jax.evaluate.sweep import SweepConfig

  f = made[1][LINEAR]
  common = ["--policy", str(f["policy"]), "--ncm", str(f["ncm"]), *EVAL, "--lambdas", "0.5,1"]
  common += ["--taus", "1"]
  _ok(["sweep", *common, "--out", str(tmp_path / "whole")])
  _ok(["sweep", *common, "--arm-chunk", "1", "--out", str(tmp_path / "grouped")])
  whole, grouped = (storage.read_json(tmp_path / d / "sweep.json") for d in ("whole", "grouped"))
  assert _means(grouped) == pytest.approx(_means(whole), rel=1e-5)
  assert not (tmp_path / "grouped" / "arms").exists()

  class Killed(Exception):
    pass

  def kill(event, info):
    if event == "validation_done":
      raise Killed

  cfg, grid = EvalConfig(num_envs=4, num_steps=20), SweepConfig(lams=(0.5, 1.0), taus=(1.0,))
  with pytest.raises(Killed):
    sweep_dir.sweep(
      tmp_path / "resumed", f["policy"], f["ncm"], cfg, grid, progress_fn=kill, arm_chunk=1
    )
  (key,) = (tmp_path / "resumed" / "arms").iterdir()
  assert len(list((key / "validation").glob("arms-*.npz"))) == 3
  _ok(["sweep", *common, "--arm-chunk", "1", "--out", str(tmp_path / "resumed")])
  resumed = storage.read_json(tmp_path / "resumed" / "sweep.json")
  assert resumed["timing"]["validation"]["arms_reused"] == 3
  assert "arms_reused" not in resumed["timing"]["heldout"]
  assert _means(resumed) == pytest.approx(_means(grouped), rel=1e-5)


def _pipeline_run(root: Path, policy: Path, ncm: Path) -> Path:
  """A finished pipeline run directory of causal_chain as `c2net explain` reads it, correcting
  `policy` with the NCM `ncm`."""
  from c2net_jax.pipeline import PipelineConfig

  config = storage.jsonable(PipelineConfig.for_preset(LINEAR, "ppo", "smoke"))
  config["policy"] = str(policy.resolve())
  shutil.copytree(ncm, root / "stages" / "fit-000000000000" / "ncm")
  storage.write_json(
    root / "summary.json",
    {
      "config": config,
      "stage_keys": {"fit": "000000000000"},
      "heldout_arm": {"lam": 0.5, "tau": 1.0},
    },
  )
  return root


def test_explain_refuses_a_run_whose_ncm_is_of_another_env(made, capsys, tmp_path):
  _, out = made
  good = _pipeline_run(tmp_path / "good", out[LINEAR]["policy"], out[LINEAR]["ncm"])
  _ok(["explain", "--run", str(good), "--step", "3"])
  assert (good / "explain" / "explanation.md").is_file()
  bad = _pipeline_run(tmp_path / "bad", out[LINEAR]["policy"], out[NONLINEAR]["ncm"])
  ncm = bad / "stages" / "fit-000000000000" / "ncm"
  _refused(["explain", "--run", str(bad), "--step", "3"], capsys, str(ncm), NONLINEAR)


def test_pipeline_refuses_a_policy_of_another_env(made, capsys, tmp_path):
  _, out = made
  policy = out[NONLINEAR]["policy"]
  argv = ["pipeline", "--env", LINEAR, "--policy", str(policy), "--out", str(tmp_path / "p")]
  _refused(argv, capsys, f"--policy {policy}", NONLINEAR)
  assert not (tmp_path / "p").exists()


def _variant_run(made, tmp_path) -> Path:
  """A copy of the causal_chain policy run as if trained with the env option gain=0.9."""
  import shutil

  import envs

  _, out = made
  run = tmp_path / "variant"
  shutil.copytree(out[LINEAR]["policy"], run)
  storage.write_json(run / "spec.json", envs.spec(LINEAR, gain=0.9).to_dict())
  config = storage.read_json(run / "config.json")
  config["train"]["env_overrides"] = {"gain": 0.9}
  storage.write_json(run / "config.json", config)
  return run


def test_a_policy_is_evaluated_on_the_env_options_it_was_trained_with(made, capsys, tmp_path):
  """evaluate, sweep and collect build the policy's env with its recorded options (gain=0.9): an
  NCM of the default build is refused, and the pipeline, which builds the default env, refuses
  the policy before writing anything."""
  _, out = made
  run = _variant_run(made, tmp_path)
  for command in ("evaluate", "sweep"):
    argv = [command, "--policy", str(run), "--ncm", str(out[LINEAR]["ncm"]), *EVAL]
    _refused(argv + ["--out", str(tmp_path / command)], capsys, "another build of causal_chain")
  data = tmp_path / "variant.npz"
  _ok(["collect", "--policy", str(run), "--transitions", "64", "--envs", "4", "--out", str(data)])
  from c2net_jax.data import Transitions

  assert Transitions.load(data).spec.config["gain"] == 0.9
  argv = ["pipeline", "--policy", str(run), "--out", str(tmp_path / "p")]
  _refused(argv, capsys, "with other env options than causal_chain has here", "gain: 0.9 != 0.5")
  assert not (tmp_path / "p").exists()


# --- artifacts that predate fingerprints ---


def test_artifacts_without_a_fingerprint_still_load_and_combine(made, tmp_path):
  """Files as the earlier code wrote them: accepted wherever their variable names fit, even
  against the other chain (whose names are the same), because nothing tells their env apart."""
  from c2net_jax.data import Transitions
  from c2net_jax.graph import CausalGraph
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.ncm.head import WeightHead

  _, out = made
  lin, non = out[LINEAR], out[NONLINEAR]
  old_data = _old_copy(non["data"], tmp_path / "old" / "transitions.npz")
  old_graph = _old_copy(non["graph"], tmp_path / "old" / "graph.json")
  old_ncm = _old_copy(non["ncm"], tmp_path / "old" / "ncm")
  old_head = _old_copy(non["head"], tmp_path / "old" / "head")
  data = Transitions.load(old_data)
  assert data.spec_fingerprint is None and data.identity == {} and data.spec.name == NONLINEAR
  assert CausalGraph.load(old_graph).identity == {}
  assert FittedNCM.load(old_ncm).identity == {} and WeightHead.load(old_head).identity == {}
  _ok(
    ["fit", "--data", str(lin["data"]), "--graph", str(old_graph), "--epochs", "2"]
    + ["--hidden", "8", "--out", str(tmp_path / "fit")]
  )
  _ok(
    ["distil", "--ncm", str(lin["ncm"]), "--data", str(old_data), "--steps", "20"]
    + ["--states", "256", "--hidden", "8", "--out", str(tmp_path / "head")]
  )
  state = ["--mode", "state", "--head", str(old_head)]
  _ok(
    ["evaluate", "--policy", str(lin["policy"]), "--ncm", str(old_ncm), *EVAL, *state]
    + ["--data", str(old_data), "--out", str(tmp_path / "eval")]
  )
  # An NCM records the env of the data it was fitted on (here the one with a fingerprint).
  assert FittedNCM.load(tmp_path / "fit" / "gnn").identity == identity.of_spec(envs.spec(LINEAR))


def test_committed_pre_fingerprint_artifacts_load():
  from c2net_jax.graph import CausalGraph
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.ncm.evaluation import LinearSCM

  results = Path(__file__).resolve().parents[1] / "experiments" / "results"
  stage = Path(__file__).resolve().parent / "data" / "pre-fingerprint-ncm"  # an earlier version's
  fitted = FittedNCM.load(stage / "ncm")
  assert fitted.identity == {} and fitted.graph.identity == {}
  assert LinearSCM.load(stage / "scm.npz").identity == {}
  for path in sorted(results.glob("graphs/*/graph*.json")):
    assert CausalGraph.load(path).identity == {}, path
  identity.check("an old NCM", fitted.identity, "hopper", identity.of_spec(envs.spec("hopper")))
