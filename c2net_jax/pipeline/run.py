"""`run_pipeline`: train -> collect -> discover -> fit [-> head] -> sweep (held-out selection) ->
report, into one run directory (`c2net pipeline`).

Each stage's output lives in `OUT/stages/<stage>-<key>/` (`c2net_jax.run_dir`): a rerun skips
finished stages, a killed run resumes at the stage it was in, and changing one option changes the
keys of that stage and everything downstream of it only (the sweep's `eval.policy_mode` reruns sweep and report only).
A killed train stage whose run has a complete checkpoint continues from it (`train.resume`, the
same final params as an uninterrupted run); any other partial stage directory is cleared and that
stage starts over. A run whose discovered graph leaves no action a path to a reward stops at the fit
with `stopped.json` (`RunDir.stopped_json`): a result of the data, which reruns would repeat.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from c2net_jax import storage
from c2net_jax.pipeline import stages
from c2net_jax.pipeline.config import PipelineConfig
from c2net_jax.run_dir import RunDir, StageProgressFn


def run_pipeline(
  config: PipelineConfig,
  out: str | Path,
  progress_fn: StageProgressFn | None = None,
  force: bool = False,
) -> dict[str, Any]:
  """Runs (or resumes) the pipeline into `out`; returns the summary dict (also written as JSON).

  A directory holding a finished run of another config is refused unless `force` (its summary and
  figures would be replaced; its finished stages are kept and reused where their keys match). One
  process at a time writes into `out` (an OS lock; a second is refused)."""
  check_devices(config)
  run = RunDir(out)
  check_out(run.root)
  with storage.locked(run.root, "pipeline"):
    check_out(run.root)
    if not force and run.summary_json.is_file() and run.config_json.is_file():
      if _stored_config(run) != config:
        raise FileExistsError(
          f"{run.root} holds a finished pipeline run of another config; "
          "choose another --out, or pass --force to rerun what changed and replace its summary"
        )
    return _run(config, run, progress_fn)


def check_out(out: str | Path) -> None:
  """Refuses, before any work, an output directory that is a file or holds files of something else
  than a pipeline run (a `c2net train` run, say), which the pipeline would write into."""
  out = Path(out)
  if out.exists() and not out.is_dir():
    raise NotADirectoryError(f"--out {out} is a file, not a directory")
  if not out.is_dir() or RunDir(out).config_json.exists():
    return
  ours = {"stages", "summary.json", "summary.md", "report.html"}  # e.g. stages carried over
  others = sorted(
    p.name
    for p in out.iterdir()
    if p.name not in ours and p.suffix != ".png" and not storage.is_temporary(p.name)
  )
  if (out / "spec.json").exists() or (out / "checkpoints").exists():
    raise FileExistsError(
      f"--out {out} is a c2net train run, not a pipeline run; correct its policy with "
      f"--policy {out}, or choose another --out (nothing was written)"
    )
  if others:
    raise FileExistsError(
      f"--out {out} holds files the pipeline did not write ({', '.join(others[:5])}); choose "
      "another --out (nothing was written)"
    )


def check_devices(config: PipelineConfig) -> None:
  """ValueError, before any work, unless the batches that `config.devices` splits (training envs
  and minibatch, collection envs, sweep envs) divide evenly over them."""
  from c2net_jax.training import options as loop_options, program as loop_program
  from c2net_jax.mesh import check_split, mesh_for

  import envs

  mesh = mesh_for(config.devices)
  if mesh is None:
    return
  check_split(config.collect.num_envs, mesh, "collection envs (collect.num_envs)")
  check_split(
    config.env_chunk or config.eval.num_envs,
    mesh,
    "sweep envs of a chunk (eval.num_envs or env_chunk)",
  )
  if config.policy is None:
    train = stages.train_config(config)
    kwargs = {"episode_length": envs.spec(config.env).episode_length, **train.brax_kwargs()}
    loop = loop_options.make_config(config.algo, kwargs)
    loop_program.check_mesh(loop, mesh, loop.batch_size)


def _stored_config(run: RunDir) -> PipelineConfig | None:
  """The config a finished run recorded (options added since at their defaults); None if it no
  longer parses."""
  try:
    return PipelineConfig.from_dict(storage.read_json(run.config_json))
  except (ValueError, TypeError):
    return None


def _run(
  config: PipelineConfig, run: RunDir, progress_fn: StageProgressFn | None
) -> dict[str, Any]:
  import envs
  from c2net_jax.ncm import NoActionRewardPath
  from c2net_jax.training.policy import load_policy

  storage.write_json(run.config_json, config)
  # This run decides again whether there is anything to correct.
  run.stopped_json.unlink(missing_ok=True)
  env = envs.make(config.env)
  ctx = stages.Context(config=config, run=run, emit=progress_fn or (lambda *a: None), env=env)

  s_train, policy_dir, train_info = stages.train(ctx)
  policy_fn, policy_params, _ = load_policy(policy_dir, expect_spec=env.spec)
  policy = lambda obs, key: policy_fn(policy_params, obs, key)  # noqa: E731
  s_collect = stages.collect(ctx, s_train, policy, policy_dir)
  s_disc, graph = stages.discover(ctx, s_collect)
  try:
    s_fit, fitted = stages.fit(ctx, s_collect, s_disc, graph)
  except NoActionRewardPath as e:  # the same data and graph stop every rerun: recorded as a result
    storage.write_json(run.stopped_json, {"stage": "fit", "error": str(e)})
    raise
  s_head, head_model = None, None
  if config.state_weights == "head":
    s_head, head_model = stages.head(ctx, s_collect, s_fit, fitted)
  keys = {"fit": s_fit.key, "train": s_train.key, **({"head": s_head.key} if s_head else {})}
  s_sweep, sweep = stages.sweep(
    ctx, keys, s_collect, s_fit, fitted, head_model, policy_fn, policy_params, policy_dir
  )
  done = [s for s in (s_train, s_collect, s_disc, s_fit, s_head, s_sweep) if s is not None]
  return stages.report(ctx, done, s_disc, graph, sweep, train_info, fitted, head_model, policy_dir)
