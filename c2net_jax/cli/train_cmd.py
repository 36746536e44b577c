"""`c2net train`: a Brax PPO/SAC baseline with checkpoints, metrics and a progress bar; `--resume DIR`."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from c2net_jax.cli.common import PresetOpt, config_from


# Overrides that an option of `c2net train` sets (and would replace silently).
_SET_BY_OPTIONS = {"seed": "--seed", "num_evals": "--num-evals"}


def _seed_list(seeds: str, seed: int, devices: int, resume, out) -> list[int]:
  """`--seeds 0,1,2` as a list, with every option it cannot go with refused."""
  try:
    seed_list = [int(s) for s in seeds.split(",") if s.strip()]
  except ValueError:
    raise ValueError(f"--seeds takes comma-separated integers, e.g. 0,1,2; got {seeds!r}") from None
  from c2net_jax.training.config import check_seeds

  check_seeds(seed_list)
  if resume is not None:
    raise ValueError("--seeds starts new runs; --resume continues one seed's run alone")
  if seed != 0:
    raise ValueError("--seeds replaces --seed; give one of them")
  if devices != 1:
    raise ValueError("--seeds trains side by side on one device; drop --devices")
  if out is not None and "{seed}" not in str(out):
    raise ValueError("with --seeds, --out must hold {seed} (one run directory per seed)")
  return seed_list


def register(app: typer.Typer) -> None:
  @app.command("train")
  def train_command(
    env: str = typer.Option(None, "--env", help="Registered env name (see `c2net envs`)."),
    algo: str = typer.Option("ppo", "--algo", help="ppo or sac (Brax's implementations)."),
    preset: PresetOpt = "smoke",
    seed: int = typer.Option(0, "--seed"),
    out: Path = typer.Option(
      None, "--out", help="Run directory (default runs/<env>-<algo>-<preset>-s<seed>)."
    ),
    num_evals: int = typer.Option(
      11,
      "--num-evals",
      help="Brax's evaluation count: the budget is trained in NUM_EVALS - 1 epochs.",
    ),
    eval_every: int = typer.Option(
      None,
      "--eval-every",
      help="Run the training-time evaluation (Brax's, stochastic policy) after every N epochs, the "
      "last and step 0 (default: the preset's; smoke 10, sb3 1, paper 2). Trained params are the same "
      "for any N; the final deterministic return is measured either way.",
    ),
    checkpoint_every: int = typer.Option(
      1, "--checkpoint-every", help="Save a checkpoint every N epochs."
    ),
    devices: int = typer.Option(
      1,
      "--devices",
      help="Split the training envs and minibatches over this many local devices (0: all); the "
      "same run up to float rounding (also when a resumed run continues on another count).",
    ),
    resume: Path = typer.Option(
      None,
      "--resume",
      help="Continue the unfinished run in this directory "
      "(from its latest checkpoint, with its saved config; from a portable state, `c2net export "
      "--state`, with the env states drawn anew). `--resume DIR1 DIR2 ...`: the runs of one config "
      "but the seed (e.g. of --seeds), continued side by side in one program on one device.",
    ),
    time_limit: float = typer.Option(
      None,
      "--time-limit",
      help="Stop, resumable, before an epoch that would end more than this many seconds after the "
      "command started (estimated from the longest epoch so far, leaving out the first, which "
      "compiles, once a later one is timed); continue with --resume.",
    ),
    seeds: str = typer.Option(
      None,
      "--seeds",
      help="Train these seeds side by side in one program on one device, e.g. 0,1,2 (each seed's "
      "params as if trained alone, up to float rounding): one run directory per seed, --out with "
      "{seed} in it (default runs/<env>-<algo>-<preset>-s{seed}). Meant for small-batch presets on a "
      "GPU (benchmarks/train_throughput.py --seeds measures the gain; on a CPU there is none); "
      "stopped, they continue with --resume DIR1 DIR2 ... (or one by one).",
    ),
    overrides: list[str] = typer.Argument(
      None,
      help="Training options as key=value, e.g. num_timesteps=50000; env.KEY=VALUE sets an option "
      "of the env's config instead (e.g. env.w_forward=5.0; the options: `c2net envs ENV`), saved "
      "in config.json.",
    ),
  ) -> None:
    """Train a baseline policy; writes config, spec, checkpoints, metrics (JSONL, tensorboard) and run.json."""
    t_command = time.perf_counter()
    from c2net_jax.cli.common import check_int, check_seed, note, parse_overrides, setup_jax

    seed_list = _seed_list(seeds, seed, devices, resume, out) if seeds is not None else None
    resumes = []
    if resume is not None:
      # `--resume DIR1 DIR2 ...`: the run directories after the first come as arguments.
      resumes = [resume, *(Path(o) for o in overrides or [] if "=" not in o)]
      keyed = len(resumes) - 1 != len(overrides or [])
      if env is not None or keyed or out is not None or eval_every is not None:
        raise ValueError(
          "--resume DIR continues a run with its saved config; drop --env, --out, --eval-every and "
          "key=value options"
        )
      if len(resumes) > 1 and devices != 1:
        raise ValueError("--resume DIR1 DIR2 ... trains side by side on one device; drop --devices")
      from c2net_jax import storage
      from c2net_jax.training.train import check_same_but_seed, resume_point

      # A finished run or one without checkpoints: a clear error before anything else.
      start = resume_point(resume)
      if len(resumes) > 1:
        check_same_but_seed(resumes)
      from c2net_jax.cli.outputs import check_output_path
      from c2net_jax.training.policy import drop_unloadable_checkpoints

      for r in resumes:
        check_output_path("--resume", r, "checkpoints")
        with storage.locked(r, "training run"):
          if drop_unloadable_checkpoints(r, note) and r == resume:  # a damaged newest one is redone
            start = resume_point(resume)
      saved = storage.read_json(resume / "config.json")
      env, algo = saved["train"]["env"], saved["train"]["algo"]
      total = saved["brax_kwargs"]["num_timesteps"]
    elif env is None:
      raise ValueError("give --env ENV to start a run, or --resume DIR to continue one")
    else:
      start = 0
    check_int("--devices", devices, 0)
    check_seed("--seed", seed)
    if time_limit is not None and not time_limit > 0:  # NaN too
      raise ValueError(f"--time-limit must be a number of seconds > 0, got {time_limit}")
    setup_jax()
    from c2net_jax.mesh import mesh_for
    from c2net_jax.training.train import (
      TrainConfig,
      check_new_run_dir,
      resume as resume_run,
      train_baseline,
    )
    import envs

    mesh = mesh_for(devices)  # more devices than this machine has: a clear error now

    if resume is None:
      envs.spec(env)  # unknown env -> clear error before anything else
      given = parse_overrides(overrides)
      for key in sorted(set(given) & set(_SET_BY_OPTIONS)):
        raise ValueError(
          f"{key}={given[key]} is set with {_SET_BY_OPTIONS[key]}; give that instead"
        )
      from c2net_jax.training.config import check_env_overrides

      env_given = {k[len("env.") :]: v for k, v in given.items() if k.startswith("env.")}
      given = {k: v for k, v in given.items() if not k.startswith("env.")}
      env_given = check_env_overrides(env, env_given)
      config = config_from(TrainConfig, locals(), overrides=given, env_overrides=env_given)
      kwargs = config.brax_kwargs()
      env_length = env_given.get("episode_length", kwargs.get("episode_length"))
      if kwargs.get("episode_length", env_length) != env_length:  # the loop's, preset's or given
        raise ValueError(
          f"env.episode_length={env_length} differs from the training episode_length "
          f"{kwargs['episode_length']}; give episode_length={env_length} too"
        )
      from c2net_jax.training import options as loop_options
      from c2net_jax.training.program import check_mesh, check_sizes, trained_steps

      episode_length = envs.spec(env, **env_given).episode_length
      loop_config = loop_options.make_config(
        algo, {"episode_length": episode_length, **kwargs}
      )  # every check, before any work
      check_mesh(loop_config, mesh, loop_config.batch_size)
      check_sizes(algo, loop_config)
      total = kwargs["num_timesteps"]
      from c2net_jax.cli.outputs import check_output_path

      if seed_list is None:
        out = out or Path("runs") / f"{env.replace(':', '-')}-{algo}-{preset}-s{seed}"
        outs = [out]
      else:
        pattern = str(out or Path("runs") / f"{env.replace(':', '-')}-{algo}-{preset}-s{{seed}}")
        outs = [Path(pattern.replace("{seed}", str(s))) for s in seed_list]
      for o in outs:
        check_output_path("--out", o, "checkpoints")
        check_new_run_dir(o)
      trained, epochs = trained_steps(algo, loop_config)
      if trained != total:
        note(
          f"num_timesteps {total:,} rounds up to whole epochs: {trained:,} steps ({epochs} epochs "
          f"of {trained // epochs:,}{', after the replay prefill' if algo == 'sac' else ''})"
        )
      before = {o: {p.name for p in o.iterdir()} if o.is_dir() else None for o in outs}
    from rich.progress import (
      BarColumn,
      Progress,
      TextColumn,
      TimeElapsedColumn,
      TimeRemainingColumn,
    )

    with Progress(
      TextColumn("[bold]train[/] {task.description}"),
      BarColumn(),
      TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
      TextColumn("{task.fields[sps]}"),
      TextColumn("eval {task.fields[ret]}"),
      TimeElapsedColumn(),
      TimeRemainingColumn(),
    ) as bar:
      several = seeds if seed_list is not None else None
      if len(resumes) > 1:
        several = ",".join(
          str(storage.read_json(r / "config.json")["train"]["seed"]) for r in resumes
        )
      name = f"{env}/{algo}" + ("" if several is None else f" seeds {several} (first shown)")
      given_kwargs = saved if resume is not None else {"episode_length": episode_length, **kwargs}
      from c2net_jax.training.program import planned_steps

      total = planned_steps(algo, given_kwargs, env, total)
      task = bar.add_task(name, total=total, completed=start, sps="", ret="-")

      def progress(step, record):
        sps = record.get("training/sps")
        ret = record.get("eval/episode_reward")  # absent on epochs without an evaluation
        bar.update(
          task,
          completed=step,
          sps=f"{sps:,.0f} steps/s" if sps else "",
          **({} if ret is None else {"ret": f"{ret:.1f}"}),
        )

      limit = None if time_limit is None else time_limit - (time.perf_counter() - t_command)
      if len(resumes) > 1:
        from c2net_jax.training.train import resume_seeds

        run_dirs = resume_seeds(resumes, progress_fn=progress, time_limit_s=limit)
      elif resume is not None:
        run_dirs = [resume_run(resume, progress_fn=progress, devices=devices, time_limit_s=limit)]
      else:
        try:
          if seed_list is not None:
            from c2net_jax.training.train import train_seeds

            run_dirs = train_seeds(
              config, seed_list, outs, progress_fn=progress, time_limit_s=limit
            )
          else:
            run_dirs = [
              train_baseline(config, out, progress_fn=progress, devices=devices, time_limit_s=limit)
            ]
        except OSError as e:  # disk full, I/O error: no half-made run directory is left
          from c2net_jax import storage

          if not isinstance(e, (FileExistsError, storage.LockedError)):  # not ours to tidy
            from c2net_jax.training.train import remove_partial_run

            for o in outs:
              remove_partial_run(o, before[o])
          raise
    stopped = [str(r) for r in run_dirs if not (r / "run.json").exists()]
    if stopped:
      from c2net_jax.training.train import resume_point

      print(
        f"stopped at the time limit after step {resume_point(stopped[0]):,} of {total:,}: continue "
        f"with `c2net train --resume {' '.join(stopped)}`"
      )
    for run_dir in run_dirs:
      if not (run_dir / "run.json").exists():
        continue
      run = json.loads((run_dir / "run.json").read_text())
      final = run.get("final_return")
      det = (
        f"; deterministic return {final['return_mean']:.2f} +- {final['return_std']:.2f} over {final['episodes']} "
        f"episodes (fall rate {final['fall_rate']:.2f})"
        if final
        else ""
      )
      print(
        f"trained {env}/{algo} seed {run['seed']} to step {run['final_step']}: final training eval "
        f"return {run['final_eval_return']:.2f}{det} -> {run_dir}"
      )
