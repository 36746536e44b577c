"""The pipeline's stages, one function each: train, collect, discover, fit, head, sweep, report.

Each takes the run's `Context` and the stages it reads, returns its `Stage` (finished) and what
later stages need, and skips its work when the stage is already finished."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from c2net_jax import identity, storage
from c2net_jax.pipeline.config import PipelineConfig
from c2net_jax.run_dir import StageProgressFn, RunDir, Stage

# The controls a sweep with controls runs (its stage key names them).
CONTROLS = ("permuted", "negated", "random", "regression", "random-graph")


@dataclasses.dataclass
class Context:
  """What every stage shares: the config, the run directory, the env and the progress callback."""

  config: PipelineConfig
  run: RunDir
  emit: StageProgressFn
  env: Any
  _data: list = dataclasses.field(default_factory=list)

  def data(self, collect: Stage):
    """The collected transitions, read once and only by stages that still have to run (a run can
    travel without them)."""
    from c2net_jax.data import Transitions

    if not self._data:
      self._data.append(Transitions.load(collect.dir / "transitions.npz"))
    return self._data[0]


def _train_resume_step(run: Path) -> int | None:
  """The step a killed train stage's run continues from: its latest complete checkpoint when it has
  one and no run.json; else None (the stage starts over, or it is done)."""
  from c2net_jax.training import checkpoint as loop_checkpoint

  if (
    (run / "run.json").exists()
    or not (run / "config.json").exists()
    or not (run / "spec.json").exists()
  ):
    return None
  steps = loop_checkpoint.resume_steps(run / "checkpoints")
  return steps[-1] if steps else None


def _returns(run_json: dict[str, Any]) -> dict[str, Any]:
  return {
    "final_eval_return": run_json["final_eval_return"],
    "final_step": run_json["final_step"],
    "final_return": (run_json.get("final_return") or {}).get("return_mean"),
  }


def train_config(c) -> Any:
  """The `TrainConfig` of the pipeline's train stage."""
  from c2net_jax.training.train import TrainConfig

  return TrainConfig(
    env=c.env, algo=c.algo, preset=c.preset, seed=c.seed, overrides=dict(c.train_overrides)
  )


def train(ctx: Context) -> tuple[Stage, Path, dict[str, Any]]:
  """Trains the baseline (or records the given `policy`); returns the stage, the policy's run
  directory and the stage's info. The env's resolved options key the stage too: a run trained on
  another version of the env is not reused."""
  import envs
  from c2net_jax.training.train import resume, train_baseline

  c = ctx.config
  if c.policy is not None and _is_brax_file(c.policy):
    return _given_brax_policy(ctx)
  if c.policy is not None:
    given = Path(c.policy)
    stage = ctx.run.stage(
      "train", {"policy": storage.read_json(given / "run.json"), "env": envs.spec(c.env).config}
    )
    info = stage.run(
      lambda d: {"policy": str(given), **_returns(storage.read_json(given / "run.json"))},
      ctx.emit,
    )
    return stage, given, info

  cfg = train_config(c)
  stage = ctx.run.stage(
    "train",
    {
      "train": cfg,
      "brax": cfg.brax_kwargs(),
      "env": envs.spec(cfg.env, **cfg.env_overrides).config,
    },
  )
  resume_step = _train_resume_step(stage.dir / "run")

  def body(d: Path) -> dict[str, Any]:
    run = d / "run"
    progress = lambda step, rec: ctx.emit("train", "progress", {"step": step, **rec})  # noqa: E731
    if resume_step is not None:
      import sys

      from c2net_jax.training.policy import drop_unloadable_checkpoints

      drop_unloadable_checkpoints(run, lambda m: print(f"c2net: note: {m}", file=sys.stderr))
      ctx.emit("train", "resume", {"dir": str(run), "step": _train_resume_step(run)})
      resume(run, progress_fn=progress, devices=c.devices)
    else:
      train_baseline(cfg, run, progress_fn=progress, devices=c.devices)
    return {**_returns(storage.read_json(run / "run.json")), "resumed_from_step": resume_step}

  info = stage.run(body, ctx.emit, keep=resume_step is not None)
  return stage, stage.dir / "run", info


def _is_brax_file(path: str) -> bool:
  from c2net_jax.training.policy import policy_format

  return policy_format(path) == "brax"


def _given_brax_policy(ctx: Context) -> tuple[Stage, Path, dict[str, Any]]:
  """The train stage of a Brax-saved `policy`: a copy of the file with its full sidecar (the
  resolved network, hidden sizes read off the params), so that the run's later readers (sweep,
  export, explain, video) load it with no options. Keyed by the file's bytes and the network."""
  import envs
  from c2net_jax.training import policy as policy_lib
  from c2net_jax.run_dir import BRAX_POLICY

  c = ctx.config
  given = Path(c.policy)
  config = policy_lib.brax_policy_config(
    given, c.policy_network, defaults={"env": c.env, "algo": c.algo}
  )
  payload = {"format": "brax", "sha256": storage.file_digest(given), **config.to_dict()}
  stage = ctx.run.stage("train", {"policy": payload, "env": envs.spec(c.env).config})

  def body(d: Path) -> dict[str, Any]:
    policy_lib.load_brax_params(given, config, ctx.env.spec)  # fits the network
    shutil.copyfile(given, d / BRAX_POLICY)
    storage.write_json(policy_lib.sidecar_path(d / BRAX_POLICY), config.to_dict())
    return {
      "policy": str(given),
      "final_eval_return": None,
      "final_step": None,
      "final_return": None,
    }

  info = stage.run(body, ctx.emit)
  return stage, stage.dir / BRAX_POLICY, info


def collect(ctx: Context, s_train: Stage, policy: Callable, policy_dir: Path) -> Stage:
  """Transitions of the deterministic policy plus the collect config's exploration noise."""
  from c2net_jax.collect import collect_transitions
  from c2net_jax.mesh import mesh_for

  cfg = ctx.config.collect
  stage = ctx.run.stage("collect", {"collect": cfg, "train": s_train.key})

  def body(d: Path) -> dict[str, Any]:
    data = collect_transitions(
      ctx.env,
      policy,
      cfg,
      meta={"policy": str(policy_dir)},
      progress_fn=lambda ev, i: ctx.emit("collect", ev, i),
      mesh=mesh_for(ctx.config.devices),
    )
    data.save(d / "transitions.npz")
    return {"transitions": len(data), "steps_per_s": len(data) / max(data.meta["run_s"], 1e-9)}

  stage.run(body, ctx.emit)
  return stage


def discover(ctx: Context, s_collect: Stage):
  """The causal graph over the transitions (graph.json, graph.dot, graph.png)."""
  from c2net_jax.discover import discover_graph
  from c2net_jax.report.figures import draw_graph
  from c2net_jax.graph import CausalGraph

  cfg = ctx.config.discover
  stage = ctx.run.stage("discover", {"discover": cfg, "collect": s_collect.key})

  def body(d: Path) -> dict[str, Any]:
    graph = discover_graph(ctx.data(s_collect), cfg)
    graph.save(d / "graph.json")
    storage.write_text(d / "graph.dot", graph.to_dot())
    draw_graph(graph, d / "graph.png")
    return {"edges": graph.num_edges}

  stage.run(body, ctx.emit)
  return stage, CausalGraph.load(stage.dir / "graph.json")


def fit(ctx: Context, s_collect: Stage, s_disc: Stage, graph):
  """The NCM on the discovered graph (`ncm_seeds` of them, averaged)."""
  from c2net_jax.ncm import FittedNCM, fit_ncm

  c = ctx.config
  stage = ctx.run.stage("fit", {"ncm": c.ncm, "seeds": c.ncm_seeds, "discover": s_disc.key})

  def body(d: Path) -> dict[str, Any]:
    fitted = fit_ncm(
      ctx.data(s_collect),
      graph,
      c.ncm,
      seeds=c.ncm_seeds,
      progress_fn=lambda ev, i: ctx.emit("fit", ev, i),
    )
    fitted.save(d / "ncm")
    return {  # the training program's compile and run apart (a new graph compiles afresh)
      "W": np.asarray(fitted.precomputed_weights).tolist(),
      "compile_s": fitted.meta["compile_s"],
      "train_s": fitted.meta["train_s"],
    }

  stage.run(body, ctx.emit)
  return stage, FittedNCM.load(stage.dir / "ncm")


def head(ctx: Context, s_collect: Stage, s_fit: Stage, fitted):
  """The NCM's W(s) distilled into a small MLP for the rollout (state_weights="head")."""
  from c2net_jax.ncm.head import WeightHead, distill_weight_head

  cfg = ctx.config.head
  stage = ctx.run.stage("head", {"head": cfg, "fit": s_fit.key, "collect": s_collect.key})

  def body(d: Path) -> dict[str, Any]:
    h = distill_weight_head(
      fitted, ctx.data(s_collect), cfg, progress_fn=lambda ev, i: ctx.emit("head", ev, i)
    )
    h.save(d / "head")
    return {"fidelity": h.fidelity}

  stage.run(body, ctx.emit)
  return stage, WeightHead.load(stage.dir / "head")


def _state_model(ctx: Context, s_collect: Stage, s_fit: Stage, fitted):
  """The linear SCM of the NCM's significant edges (Table 1's world model), fitted on the collected
  transitions and kept beside the NCM (fit/scm.npz, derived from that stage's output), so that a run
  carried without its transitions still scores state prediction; None when neither is there."""
  from c2net_jax.ncm.evaluation import LinearSCM, significant_scm

  path = s_fit.dir / "scm.npz"
  if path.is_file():
    scm = LinearSCM.load(path)
    identity.check(str(path), scm.identity, f"the NCM in {s_fit.dir}", fitted.identity)
    return scm
  if not (s_collect.dir / "transitions.npz").is_file():
    ctx.emit(
      "sweep", "note", {"message": "no transitions and no fit/scm.npz: state prediction not scored"}
    )
    return None
  scm = significant_scm(fitted, ctx.data(s_collect))
  scm.save(path)
  return scm


def sweep(
  ctx: Context,
  keys: dict[str, str],
  s_collect: Stage,
  s_fit: Stage,
  fitted,
  head_model,
  policy_fn,
  policy_params,
  policy_dir: Path,
):
  """Chooses (lambda, tau) on validation seeds and reports it on held-out seeds (sweep.json)."""
  from c2net_jax.evaluate.rollout import rollout_for
  from c2net_jax.mesh import mesh_for
  from c2net_jax.evaluate import sweep_dir
  from c2net_jax.evaluate.sweep import write_result
  from c2net_jax.training.policy import load_policy

  c = ctx.config
  payload = {
    "eval": c.eval,
    "sweep": c.sweep,
    **keys,
    "controls": CONTROLS if c.controls else False,
  }
  stage = ctx.run.stage("sweep", payload)
  state_source = head_model if head_model is not None else fitted

  def body(d: Path) -> dict[str, Any]:
    env_id = identity.of_spec(ctx.env.spec)
    identity.check(str(s_fit.dir / "ncm"), fitted.identity, f"the run {ctx.run.root}", env_id)
    if head_model is not None:
      where = ctx.run.root / "stages" / f"head-{keys['head']}" / "head"
      identity.check(str(where), head_model.identity, f"the run {ctx.run.root}", env_id)
    eval_policy_fn = (
      policy_fn
      if c.eval.policy_mode == "deterministic"
      else load_policy(policy_dir, expect_spec=ctx.env.spec, policy_mode=c.eval.policy_mode)[0]
    )
    scm = _state_model(ctx, s_collect, s_fit, fitted)
    mesh = mesh_for(c.devices)
    rollout = rollout_for(
      ctx.env, eval_policy_fn, ctx.env.spec, c.eval, state_source, scm, mesh, c.env_chunk
    )
    progress = lambda ev, i: ctx.emit("sweep", ev, i)  # noqa: E731
    weightings = None
    if c.controls:
      keep = d / "weightings.json"  # drawn by an earlier attempt: the same controls again
      data = None
      if not keep.is_file():
        if (s_collect.dir / "transitions.npz").is_file():
          data = ctx.data(s_collect)
        else:
          ctx.emit(
            "sweep",
            "note",
            {"message": "no transitions: regression and random-graph controls not run"},
          )
      weightings = sweep_dir.control_weightings(fitted, c.seed, data, progress, keep)
    ncm_params = state_source.params if c.eval.mode == "state" else None
    result = sweep_dir.run_sweep(
      rollout,
      ctx.env.spec,
      policy_params,
      fitted,
      c.sweep,
      ncm_params,
      weightings,
      scm,
      progress,
      arm_chunk=c.arm_chunk,
      cache=d / "arms",
    )
    result["num_steps"] = rollout.num_steps
    write_result(d / "sweep.json", {**result, **identity.of_spec(ctx.env.spec)})
    shutil.rmtree(d / "arms", ignore_errors=True)  # the groups a killed attempt would reuse
    return {
      "chosen": result["chosen"],
      "heldout_pct_change": result["heldout"]["return"]["pct_change"],
    }

  # keep: what a killed attempt finished (its arm groups, its control weightings) is reused.
  stage.run(body, ctx.emit, keep=True)
  return stage, storage.read_json(stage.dir / "sweep.json")


def report(
  ctx: Context,
  stages: list[Stage],
  s_disc: Stage,
  graph,
  sweep_result: dict[str, Any],
  train_info: dict[str, Any],
  fitted,
  head_model,
  policy_dir: Path,
) -> dict[str, Any]:
  """The run's figures, summary.md and summary.json; returns the summary."""
  from c2net_jax.report import figures, markdown

  c, out = ctx.config, ctx.run.root
  s_sweep = stages[-1]
  stage = ctx.run.stage("report", {"sweep": s_sweep.key, "discover": s_disc.key})
  spec = ctx.env.spec
  sweep = sweep_result

  def body(d: Path) -> dict[str, Any]:
    title = f"C2-Net on {c.env} ({c.algo}, {c.preset})"
    figures.plot_reward_curves(sweep, out / "reward_curves.png", title)
    figures.plot_heatmap(sweep["grid"], out / "lambda_tau_heatmap.png")
    figures.plot_forward(sweep, out / "forward_displacement.png")
    figures.plot_fall_hist(sweep, out / "fall_times.png", sweep["num_steps"])
    figures.plot_bars(
      [{"label": f"{c.env}/{c.algo}", **sweep["heldout"]}], out / "raw_vs_corrected.png"
    )
    if (s_disc.dir / "graph.png").is_file():
      shutil.copyfile(s_disc.dir / "graph.png", out / "causal_graph.png")
    else:  # a run carried without its figures draws it again
      figures.draw_graph(graph, out / "causal_graph.png")
    stage_times = {s.name: s.info().get("wall_s") for s in stages}
    summary = {
      "config": c,
      "policy_mode": sweep.get("policy_mode", "deterministic"),
      "device": jax.devices()[0].device_kind,
      "jax": jax.__version__,
      "packages": storage.package_versions(),
      "stage_wall_s": stage_times,
      "stage_keys": {s.name: s.key for s in stages},
      "state_weights": {
        "source": c.state_weights,
        **({"fidelity": head_model.fidelity} if head_model is not None else {}),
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
    storage.write_text(
      ctx.run.summary_md, markdown.pipeline_summary_markdown(storage.jsonable(summary))
    )
    storage.write_json(ctx.run.summary_json, summary)
    from c2net_jax.report import explain
    from c2net_jax.report.html import page

    wanted = c.explain and explain.written(out) is None
    explanation = explain.page_explanation(out) if wanted else None
    page.write([out], explanations=[explanation])  # RUN/report.html, from the files just written
    return {"summary": str(ctx.run.summary_json)}

  stage.run(body, ctx.emit)
  return storage.read_json(ctx.run.summary_json)
