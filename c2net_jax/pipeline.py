"""`c2net pipeline`: train -> collect -> discover -> fit [-> head] -> sweep (held-out selection) -> report.

Each stage's output lives in `OUT/stages/<stage>-<key>/`, where the key hashes the stage's resolved
config and the keys of its inputs. A stage is done once its `done.json` exists (written atomically
last), so a rerun skips finished stages, a killed run resumes at the stage it was in, and changing
one option changes the keys of that stage and everything downstream of it only (`policy_mode`, the
policy evaluated, is a sweep option: collect always uses the deterministic policy plus its own
exploration noise, so changing it reruns sweep and report only). A killed train stage
whose run has a complete checkpoint continues from it (`train.resume`, the same final params as an
uninterrupted run); any other partial stage directory is cleared and that stage starts over.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from c2net_jax import storage

STAGES = (
  "train",
  "collect",
  "discover",
  "fit",
  "head",
  "sweep",
  "report",
)  # head: state_weights="head" only


# The CPU-sized settings the `smoke` and `sb3` presets start from.
_CPU_BASE = dict(
  num_transitions=20_000,
  collect_envs=64,
  ncm_epochs=20,
  ncm_hidden=64,
  ncm_seeds=1,
  eval_envs=64,
  eval_steps=None,
)


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
  """The whole method's options; `preset` picks CPU-sized (`smoke`), trained-on-CPU (`sb3`) or GPU-sized
  (`paper`) budgets.

  `policy_mode`: the policy the sweep evaluates, "deterministic" (tanh of the Gaussian mean, the
  default) or "stochastic" (sampled, with noise shared by all arms); see `policy.load_policy`.
  `state_refresh`: with `mode="state"`, the NCM weights are recomputed every that many steps
  (`evaluate.EvalConfig`); like `policy_mode`, it reruns only sweep and report.
  `controls`: the sweep also runs placebo weightings (`c2net_jax.controls`) in the same call, and the
  summary says whether the gain is attributable to the causal weights (mode precomputed only).
  `policy`: a trained run or compact baseline directory (`c2net export`) to correct instead of
  training one: the train stage then records that policy (keyed by its run.json) and trains nothing;
  its env and algo must be `env` and `algo`.
  `state_weights`: with `mode="state"`, "exact" (the NCM's W(s) at every step, one reverse pass per
  state) or "head" (a `weight_head.WeightHead` distilled from the NCM in stage `head`: a small MLP, so
  mode state costs about what precomputed does; its held-out fidelity is in the summary), trained
  for `head_steps` Adam steps.
  """

  env: str = "hopper"
  algo: str = "ppo"
  preset: str = "smoke"
  seed: int = 0
  policy: str | None = None
  train_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
  num_transitions: int = 20_000
  collect_envs: int = 64
  collect_noise: float = 0.1
  discover_test: str = "fisherz"
  discover_alpha: float = 0.01
  discover_threshold: float = 0.1
  ncm_model: str = "gnn"
  ncm_epochs: int = 20
  ncm_hidden: int = 64
  ncm_seeds: int = 1
  eval_envs: int = 64
  eval_steps: int | None = None
  mode: str = "precomputed"
  reward: str = "total"
  weighting: str = "effect"
  lams: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0)
  taus: tuple[float, ...] = (0.1, 0.5, 1.0, 5.0)
  policy_mode: str = "deterministic"
  state_refresh: int = 1
  state_weights: str = "exact"
  head_steps: int = 4000
  controls: bool = False

  def __post_init__(self):
    if self.policy is not None:
      _check_policy_dir(self.policy, self.env, self.algo)
    from c2net_jax.evaluate import check_options
    from c2net_jax.weight_head import check_state_weights

    check_options(
      mode=self.mode,
      weighting=self.weighting,
      policy_mode=self.policy_mode,
      state_refresh=self.state_refresh,
    )  # before anything trains
    check_state_weights(self.state_weights, self.mode)
    if self.controls and self.mode != "precomputed":
      raise ValueError("controls run with mode 'precomputed' only")

  @classmethod
  def for_preset(
    cls, env: str, algo: str = "ppo", preset: str = "smoke", **overrides
  ) -> "PipelineConfig":
    if preset == "paper":
      # GPU budget: 4096 envs per arm over full 1000-step episodes; a 3 x 3 grid (10 arms with
      # lambda = 0) keeps validation + held-out at ~80M env steps.
      base = dict(
        num_transitions=20_000,
        collect_envs=1024,
        ncm_epochs=50,
        ncm_hidden=128,
        ncm_seeds=4,
        eval_envs=4096,
        lams=(0.25, 0.5, 1.0),
        taus=(0.5, 1.0, 2.0),
      )
    elif preset == "smoke":
      base = dict(_CPU_BASE)
      if env in ("hopper", "walker2d", "humanoid") or env.startswith("azureloong"):
        # CPU budget: the paper's 500-step window and a 3 x 2 grid (7 arms with lambda = 0).
        base.update(eval_steps=500, lams=(0.25, 0.5, 1.0), taus=(0.5, 2.0))
      if env == "humanoid" or env.startswith("azureloong"):
        # Graphs of ~500 nodes and thousands of edges: at hidden 64 the fit alone ran > 20 min on 2
        # cores; at 32 (4x fewer FLOPs per node) the humanoid PPO smoke fit took 46 min there under a
        # load of 4-6 (before the GNN computed only what its readout needs).
        base.update(ncm_hidden=32)
    elif preset == "sb3":
      # Trained baselines on a CPU: the smoke settings, but full 1000-step episodes and 128 paired
      # episodes per arm (a 3 x 2 grid: 7 arms).
      base = dict(_CPU_BASE, eval_envs=128, lams=(0.25, 0.5, 1.0), taus=(0.5, 2.0))
      if env == "humanoid":
        base.update(ncm_hidden=32)
    else:
      raise ValueError(f"unknown preset {preset!r}; presets: smoke, sb3, paper")
    base.update(overrides)
    return cls(env=env, algo=algo, preset=preset, **base)


def policy_run(path: str | Path) -> dict[str, Any]:
  """The run.json of a finished run or compact baseline given as `--policy`; ValueError otherwise."""
  run_json = Path(path) / "run.json"
  if not run_json.is_file():
    raise ValueError(
      f"--policy {path}: not a finished c2net train run or compact baseline (no run.json)"
    )
  return storage.read_json(run_json)


def _check_policy_dir(path: str, env: str, algo: str) -> None:
  """ValueError unless `path` is a finished run (or compact baseline) of `env` with `algo`."""
  run = policy_run(path)
  if (run.get("env"), run.get("algo")) != (env, algo):
    raise ValueError(
      f"--policy {path} holds a {run.get('env')}/{run.get('algo')} policy, not {env}/{algo}"
    )


def _without_later_defaults(cfg: Any, later: dict[str, Any]) -> dict[str, Any]:
  """`cfg` as a key payload, without the fields in `later` (options added after runs existed) that
  are at their default, so that earlier runs keep their stage keys."""
  return {k: v for k, v in storage.jsonable(cfg).items() if not (k in later and v == later[k])}


def _key(payload: Any) -> str:
  return hashlib.sha256(json.dumps(storage.jsonable(payload), sort_keys=True).encode()).hexdigest()[
    :12
  ]


class _Stage:
  def __init__(self, root: Path, name: str, payload: dict[str, Any]):
    self.name = name
    self.key = _key(payload)
    self.dir = root / "stages" / f"{name}-{self.key}"
    self.payload = payload

  @property
  def done(self) -> bool:
    return (self.dir / "done.json").exists()

  def start(self, keep: bool = False) -> Path:
    """The stage's directory; what a killed earlier attempt left is cleared unless `keep`."""
    if self.dir.exists() and not keep:  # a killed earlier attempt: start this stage over
      shutil.rmtree(self.dir)
    self.dir.mkdir(parents=True, exist_ok=True)
    storage.write_json(self.dir / "config.json", self.payload)
    return self.dir

  def finish(self, info: dict[str, Any]) -> None:
    storage.write_json(self.dir / "done.json", {"stage": self.name, "key": self.key, **info})

  def info(self) -> dict[str, Any]:
    return storage.read_json(self.dir / "done.json")


ProgressFn = Callable[[str, str, dict[str, Any]], None]  # (stage, event, info)


def _train_resume_step(run: Path) -> int | None:
  """The step a killed train stage's run continues from: its latest complete checkpoint when it has
  one and no run.json; else None (the stage starts over, or it is done)."""
  from c2net_jax import train_loop

  if (
    (run / "run.json").exists()
    or not (run / "config.json").exists()
    or not (run / "spec.json").exists()
  ):
    return None
  steps = train_loop.resumable_steps(run / "checkpoints")
  return steps[-1] if steps else None


def run_pipeline(
  config: PipelineConfig, out: str | Path, progress_fn: ProgressFn | None = None
) -> dict[str, Any]:
  """Runs (or resumes) the pipeline into `out`; returns the summary dict (also written as JSON)."""
  import envs
  from c2net_jax import report
  from c2net_jax.collect import CollectConfig, collect_transitions
  from c2net_jax.data import Transitions
  from c2net_jax.discover import DiscoverConfig, discover_graph, draw_graph
  from c2net_jax.evaluate import EvalConfig, SweepConfig, rollout_for, sweep_and_select
  from c2net_jax.graph import CausalGraph
  from c2net_jax.ncm import FittedNCM, NCMConfig, fit_ncm
  from c2net_jax.ncm_eval import LinearSCM, significant_scm
  from c2net_jax.policy import load_policy
  from c2net_jax.train import TrainConfig, resume, train_baseline
  from c2net_jax.weight_head import HeadConfig, WeightHead, distill_weight_head

  out = Path(out)
  out.mkdir(parents=True, exist_ok=True)
  emit = progress_fn or (lambda *a: None)
  spec = envs.spec(config.env)
  storage.write_json(out / "pipeline_config.json", config)
  timings: dict[str, float] = {}

  def run_stage(
    stage: _Stage, body: Callable[[Path], dict[str, Any]], keep: bool = False
  ) -> dict[str, Any]:
    if stage.done:
      emit(stage.name, "skipped", {"dir": str(stage.dir)})
      return stage.info()
    emit(stage.name, "start", {"dir": str(stage.dir)})
    t0 = time.perf_counter()
    d = stage.start(keep=keep)
    info = body(d)
    info["wall_s"] = time.perf_counter() - t0
    stage.finish(info)
    timings[stage.name] = info["wall_s"]
    emit(stage.name, "done", info)
    return info

  # 1. train
  train_cfg = TrainConfig(
    env=config.env,
    algo=config.algo,
    preset=config.preset,
    seed=config.seed,
    overrides=dict(config.train_overrides),
  )
  # The env's resolved options (its physics backend among them) key the stage too: a run trained on
  # another version of the env is not reused.
  if config.policy is not None:  # a given policy: the stage is keyed by what that policy is
    given = Path(config.policy)
    s_train = _Stage(
      out,
      "train",
      {"policy": storage.read_json(given / "run.json"), "env": envs.spec(config.env).config},
    )
  else:
    s_train = _Stage(
      out,
      "train",
      {
        "train": train_cfg,
        "brax": train_cfg.brax_kwargs(),
        "env": envs.spec(train_cfg.env, **train_cfg.env_overrides).config,
      },
    )

  resume_step = None if config.policy is not None else _train_resume_step(s_train.dir / "run")

  def do_given(d: Path):
    r = storage.read_json(given / "run.json")
    return {
      "policy": str(given),
      "final_eval_return": r["final_eval_return"],
      "final_step": r["final_step"],
      "final_return": (r.get("final_return") or {}).get("return_mean"),
    }

  def do_train(d: Path):
    run = d / "run"
    progress = lambda step, rec: emit("train", "progress", {"step": step, **rec})  # noqa: E731
    if resume_step is not None:
      emit("train", "resume", {"dir": str(run), "step": resume_step})
      resume(run, progress_fn=progress)
    else:
      train_baseline(train_cfg, run, progress_fn=progress)
    r = storage.read_json(run / "run.json")
    return {
      "final_eval_return": r["final_eval_return"],
      "final_step": r["final_step"],
      "final_return": (r.get("final_return") or {}).get("return_mean"),
      "resumed_from_step": resume_step,
    }

  if config.policy is not None:
    train_info = run_stage(s_train, do_given)
    run_dir = given
  else:
    train_info = run_stage(s_train, do_train, keep=resume_step is not None)
    run_dir = s_train.dir / "run"
  env = envs.make(config.env)
  policy_fn, policy_params, _ = load_policy(run_dir, expect_spec=env.spec)

  # 2. collect
  collect_cfg = CollectConfig(
    num_transitions=config.num_transitions,
    num_envs=config.collect_envs,
    noise_std=config.collect_noise,
    seed=config.seed,
  )
  s_collect = _Stage(out, "collect", {"collect": collect_cfg, "train": s_train.key})

  def do_collect(d: Path):
    pol = lambda obs, key: policy_fn(policy_params, obs, key)  # noqa: E731
    data = collect_transitions(
      env,
      pol,
      collect_cfg,
      meta={"policy": str(run_dir)},
      progress_fn=lambda ev, i: emit("collect", ev, i),
    )
    data.save(d / "transitions.npz")
    return {"transitions": len(data), "steps_per_s": len(data) / max(data.meta["run_s"], 1e-9)}

  run_stage(s_collect, do_collect)
  _data: list[Transitions] = []

  def data() -> (
    Transitions
  ):  # read only by stages that still have to run (runs can travel without it)
    if not _data:
      _data.append(Transitions.load(s_collect.dir / "transitions.npz"))
    return _data[0]

  # 3. discover
  disc_cfg = DiscoverConfig(
    test=config.discover_test, alpha=config.discover_alpha, threshold=config.discover_threshold
  )
  s_disc = _Stage(out, "discover", {"discover": disc_cfg, "collect": s_collect.key})

  def do_discover(d: Path):
    graph = discover_graph(data(), disc_cfg)
    graph.save(d / "graph.json")
    storage.write_text(d / "graph.dot", graph.to_dot())
    draw_graph(graph, d / "graph.png")
    return {"edges": graph.num_edges}

  run_stage(s_disc, do_discover)
  graph = CausalGraph.load(s_disc.dir / "graph.json")

  # 4. fit
  ncm_cfg = NCMConfig(
    model=config.ncm_model, hidden=config.ncm_hidden, epochs=config.ncm_epochs, seed=config.seed
  )
  s_fit = _Stage(
    out,
    "fit",
    {
      "ncm": _without_later_defaults(ncm_cfg, {"train_dtype": "float32"}),
      "seeds": config.ncm_seeds,
      "discover": s_disc.key,
    },
  )

  def do_fit(d: Path):
    fitted = fit_ncm(
      data(), graph, ncm_cfg, seeds=config.ncm_seeds, progress_fn=lambda ev, i: emit("fit", ev, i)
    )
    fitted.save(d / "ncm")
    return {"W": np.asarray(fitted.precomputed_weights).tolist()}

  run_stage(s_fit, do_fit)
  fitted = FittedNCM.load(s_fit.dir / "ncm")

  # 4b. head (state_weights="head"): the NCM's W(s) distilled into a small MLP for the rollout
  s_head, head = None, None
  if config.state_weights == "head":
    head_cfg = HeadConfig(steps=config.head_steps, seed=config.seed)
    s_head = _Stage(out, "head", {"head": head_cfg, "fit": s_fit.key, "collect": s_collect.key})

    def do_head(d: Path):
      h = distill_weight_head(
        fitted, data(), head_cfg, progress_fn=lambda ev, i: emit("head", ev, i)
      )
      h.save(d / "head")
      return {"fidelity": h.fidelity}

    run_stage(s_head, do_head)
    head = WeightHead.load(s_head.dir / "head")
  state_source = head if head is not None else fitted  # what mode state takes W(s) from

  # 5. sweep: choose (lambda, tau) on validation seeds, report on held-out seeds
  eval_cfg = EvalConfig(
    num_envs=config.eval_envs,
    num_steps=config.eval_steps,
    mode=config.mode,
    reward=config.reward,
    weighting=config.weighting,
    seed=config.seed,
    policy_mode=config.policy_mode,
    state_refresh=config.state_refresh,
  )
  sweep_cfg = SweepConfig(lams=tuple(config.lams), taus=tuple(config.taus))
  eval_payload = _without_later_defaults(
    eval_cfg, {"policy_mode": "deterministic", "state_refresh": 1}
  )
  # "records" 2: the sweep also scores the causal model's state prediction along each arm (runs made
  # before it existed rerun their sweep and report once).
  sweep_payload = {
    "eval": eval_payload,
    "sweep": sweep_cfg,
    "fit": s_fit.key,
    "train": s_train.key,
    "records": 2,
  }
  if s_head is not None:  # only then: earlier runs keep their keys
    sweep_payload["head"] = s_head.key
  if config.controls:
    sweep_payload["controls"] = True
  s_sweep = _Stage(out, "sweep", sweep_payload)

  def _state_model():
    """The linear SCM of the NCM's significant edges (Table 1's world model), fitted on the collected
    transitions and kept beside the NCM (fit/scm.npz, derived from that stage's output), so that a run
    carried without its transitions still scores state prediction; None when neither is there."""
    path = s_fit.dir / "scm.npz"
    if path.is_file():
      return LinearSCM.load(path)
    if not (s_collect.dir / "transitions.npz").is_file():
      emit(
        "sweep",
        "note",
        {"message": "no transitions and no fit/scm.npz: state prediction not scored"},
      )
      return None
    scm = significant_scm(fitted, data())
    scm.save(path)
    return scm

  def do_sweep(d: Path):
    eval_policy_fn = (
      policy_fn
      if config.policy_mode == "deterministic"
      else load_policy(run_dir, expect_spec=env.spec, policy_mode=config.policy_mode)[0]
    )
    scm = _state_model()
    rollout = rollout_for(env, eval_policy_fn, env.spec, eval_cfg, state_source, state_model=scm)
    if config.controls:
      from c2net_jax import controls

      W = fitted.precomputed_weights
      result = controls.as_sweep_result(
        controls.sweep_with_controls(
          rollout, env.spec, policy_params, W, sweep_cfg, state_model=scm
        )
      )
    else:
      result = sweep_and_select(
        rollout,
        env.spec,
        policy_params,
        fitted.precomputed_weights,
        state_source.params if config.mode == "state" else None,
        sweep_cfg,
        state_model=scm,
      )
    result["num_steps"] = rollout.num_steps
    storage.write_json(d / "sweep.json", result)
    return {
      "chosen": result["chosen"],
      "heldout_pct_change": result["heldout"]["return"]["pct_change"],
    }

  run_stage(s_sweep, do_sweep)
  sweep = storage.read_json(s_sweep.dir / "sweep.json")

  # 6. report
  s_report = _Stage(out, "report", {"sweep": s_sweep.key, "discover": s_disc.key})

  def do_report(d: Path):
    title = f"C2-Net on {config.env} ({config.algo}, {config.preset})"
    report.plot_reward_curves(sweep, out / "reward_curves.png", title)
    report.plot_heatmap(sweep["grid"], out / "lambda_tau_heatmap.png")
    report.plot_forward(sweep, out / "forward_displacement.png")
    report.plot_fall_hist(sweep, out / "fall_times.png", sweep["num_steps"])
    report.plot_bars(
      [{"label": f"{config.env}/{config.algo}", **sweep["heldout"]}], out / "raw_vs_corrected.png"
    )
    if (s_disc.dir / "graph.png").is_file():
      shutil.copyfile(s_disc.dir / "graph.png", out / "causal_graph.png")
    else:  # a run packed without its figures (experiments/gpu/pack_runs.py) draws it again
      draw_graph(graph, out / "causal_graph.png")
    stages = [s for s in (s_train, s_collect, s_disc, s_fit, s_head, s_sweep) if s is not None]
    stage_times = {s.name: s.info().get("wall_s") for s in stages}
    final = train_info.get("final_return")
    extra = {
      "device": jax.devices()[0].device_kind,
      **({"policy": str(run_dir)} if config.policy else {}),
      "baseline final eval return (training eval: Brax default, stochastic policy)": f"{train_info['final_eval_return']:.2f}",
      **(
        {"baseline deterministic return (run.json final_return)": f"{final:.2f}"}
        if final is not None
        else {}
      ),
      "graph edges": graph.num_edges,
      **(
        {
          "state weights": "distilled head, held-out r2_state {r2_state:.3f}, rel. error {rel_error:.3f}".format(
            **head.fidelity
          )
        }
        if head is not None
        else {}
      ),
      **{f"wall time, {k}": f"{v:.1f} s" for k, v in stage_times.items() if v is not None},
    }
    text = report.summary_markdown(title, sweep, extra)
    if "controls" in sweep:
      from c2net_jax import controls

      text += "\n" + controls.markdown(sweep)
    storage.write_text(out / "summary.md", text)
    summary = {
      "config": config,
      "policy_mode": sweep.get("policy_mode", "deterministic"),
      "device": jax.devices()[0].device_kind,
      "jax": jax.__version__,
      "packages": storage.package_versions(),
      "stage_wall_s": stage_times,
      "stage_keys": {s.name: s.key for s in stages},
      "state_weights": {
        "source": config.state_weights,
        **({"fidelity": head.fidelity} if head is not None else {}),
      },
      "baseline_final_eval_return": train_info["final_eval_return"],
      "baseline_final_return": train_info.get("final_return"),
      "graph_edges": graph.num_edges,
      "precomputed_weights": {
        "actions": list(spec.action_names),
        "rewards": list(spec.reward_names),
        "W": np.asarray(fitted.precomputed_weights).tolist(),
      },
      "chosen": sweep["chosen"],
      "heldout_arm": sweep["heldout_arm"],
      "heldout": sweep["heldout"],
      "grid": sweep["grid"],
      "sweep_timing": sweep["timing"],
      **({"controls": sweep["controls"]} if "controls" in sweep else {}),
    }
    storage.write_json(out / "summary.json", summary)
    return {"summary": str(out / "summary.json")}

  run_stage(s_report, do_report)
  return storage.read_json(out / "summary.json")
