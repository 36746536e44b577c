"""`c2net pipeline`: the whole method in one resumable command."""

from __future__ import annotations

from pathlib import Path

import typer

from c2net_jax.cli.common import (
  ActionSquaresOpt,
  EnvChunkOpt,
  ModeOpt,
  PolicyNetworkOpt,
  PresetOpt,
  RewardOpt,
  StateRefreshOpt,
  TestOpt,
  WeightingOpt,
)


def register(app: typer.Typer) -> None:
  @app.command("pipeline")
  def pipeline_command(
    env: str = typer.Option(
      None,
      "--env",
      help="Registered env name (see `c2net envs`; default hopper, or the env of --policy).",
    ),
    algo: str = typer.Option(
      None, "--algo", help="Baseline algorithm: ppo or sac (default ppo, or that of --policy)."
    ),
    policy: Path = typer.Option(
      None,
      "--policy",
      help="Correct this trained run or compact baseline "
      "(`c2net export`), or Brax-saved params file (see --policy-network), instead of training "
      "one; the train stage is skipped.",
    ),
    policy_network: PolicyNetworkOpt = None,
    preset: PresetOpt = "smoke",
    out: Path = typer.Option(
      None, "--out", help="Output directory (default runs/pipeline-<env>-<algo>-<preset>)."
    ),
    seed: int = typer.Option(0, "--seed"),
    mode: ModeOpt = "precomputed",
    reward: RewardOpt = "total",
    weighting: WeightingOpt = "effect",
    policy_mode: str = typer.Option(
      "deterministic",
      "--policy-mode",
      help="Policy the sweep evaluates: deterministic (tanh of the Gaussian mean, "
      "the default) or stochastic (sampled, as Brax's training evaluation does; "
      "all arms share the noise). Changing it reruns only sweep and report.",
    ),
    state_refresh: StateRefreshOpt = 1,
    state_weights: str = typer.Option(
      "exact",
      "--state-weights",
      help="Mode state: exact (the NCM's W(s), a reverse pass per state and step) or "
      "head (a small MLP distilled from the NCM in stage `head`; about precomputed's cost).",
    ),
    test: TestOpt = "fisherz",
    action_squares: ActionSquaresOpt = False,
    eval_envs: int = typer.Option(
      None, "--eval-envs", help="Parallel envs per arm in the sweep (default: the preset's)."
    ),
    eval_steps: int = typer.Option(
      None, "--eval-steps", help="Steps per evaluation episode (default: the preset's)."
    ),
    controls: bool = typer.Option(
      False,
      "--controls",
      help="Also sweep placebo weightings (permuted W, -W, random W) "
      "in the same call; the summary says whether the gain is attributable to the causal weights.",
    ),
    devices: int = typer.Option(
      1,
      "--devices",
      help="Local devices the training, collection and sweep are split over (0: all; the same "
      "numbers to float tolerance).",
    ),
    env_chunk: EnvChunkOpt = None,
    arm_chunk: int = typer.Option(
      None,
      "--arm-chunk",
      help="Sweep the arms in groups of this many, each kept as it finishes, so a killed sweep "
      "resumes at its first unfinished group (default: the preset's; paper 16, else all at once).",
    ),
    explain: bool = typer.Option(
      True,
      "--explain/--no-explain",
      help="Explain one decision on the report page (a policy rollout and an NCM Jacobian: two "
      "compiles, most of the report's time); --no-explain leaves it out.",
    ),
    force: bool = typer.Option(
      False,
      "--force",
      help="Rerun into an --out that holds a finished run of another config (what changed reruns; "
      "its summary and figures are replaced).",
    ),
  ) -> None:
    """Train -> collect -> discover -> fit -> sweep lambda/tau (held-out) -> evaluate -> summary."""
    from c2net_jax.cli.common import check_int, check_seed, setup_jax

    check_seed("--seed", seed)
    for flag, value in (
      ("--eval-envs", eval_envs),
      ("--eval-steps", eval_steps),
      ("--state-refresh", state_refresh),
      ("--env-chunk", env_chunk),
      ("--arm-chunk", arm_chunk),
      ("--devices", devices),
    ):
      if value is not None:
        check_int(flag, value, None)  # the config checks the lower bounds
    setup_jax()
    import envs
    from c2net_jax.pipeline import PipelineConfig, run_pipeline
    from c2net_jax.training.policy import parse_policy_network, policy_env_algo, policy_format

    network = parse_policy_network(policy_network)
    if policy is not None:
      given_env, given_algo = policy_env_algo(policy, network)
      env, algo = env or given_env, algo or given_algo
      if env is None and policy_format(policy) == "brax":
        raise ValueError(
          f"--policy {policy}: a Brax-saved policy needs its env: --env NAME (or env=NAME in "
          "--policy-network or its sidecar)"
        )
    env, algo = env or "hopper", algo or "ppo"
    envs.spec(env)
    sizes = {k: v for k, v in (("num_envs", eval_envs), ("num_steps", eval_steps)) if v is not None}
    config = PipelineConfig.for_preset(
      env,
      algo,
      preset,
      seed=seed,
      policy=None if policy is None else str(policy),
      policy_network=network,
      discover={"test": test, "action_squares": action_squares},
      eval={
        "mode": mode,
        "reward": reward,
        "weighting": weighting,
        "policy_mode": policy_mode,
        "state_refresh": state_refresh,
        **sizes,
      },
      state_weights=state_weights,
      controls=controls,
      devices=devices,
      env_chunk=env_chunk,
      explain=explain,
      **({} if arm_chunk is None else {"arm_chunk": arm_chunk}),
    )
    from c2net_jax.evaluate.correct import reward_mix

    reward_mix(envs.spec(env), reward)  # an unknown component fails before training
    out = out or Path("runs") / (
      f"pipeline-{env.replace(':', '-')}-{algo}-{preset}"
      if policy is None
      else f"pipeline-{policy.name}"
    )
    from c2net_jax import storage
    from c2net_jax.cli.outputs import check_output_path
    from c2net_jax.pipeline import check_out

    check_out(out)  # before any work: a file, a train run or another program's directory
    check_output_path("--out", out)
    storage.remove_stale_temporaries(out, recursive=True)  # what killed writes left in the run
    if policy is not None and Path(policy).is_dir():
      from c2net_jax.training.policy import check_params

      check_params(policy)  # a damaged checkpoint is named before the first stage
    from rich.console import Console

    console = Console(stderr=True)

    def progress(stage, event, info):
      if event == "progress":
        ret = info.get("eval/episode_reward")
        console.print(
          f"  [dim]{stage}[/] step {info.get('step', 0):,}"
          + (f"  eval return {ret:.1f}" if ret is not None else "")
        )
      elif event == "resume":
        console.print(f"[bold]{stage}[/] resuming from the checkpoint at step {info['step']:,}")
      elif event in ("validation_done", "heldout_done"):
        console.print(
          f"  [dim]{stage}[/] {info['seeds']} seeds done: {info['arms']} arms, run {info['run_s']:.1f} s"
        )
      elif event in ("start", "skipped", "done"):
        extra = f" ({info['wall_s']:.1f} s)" if event == "done" else ""
        console.print(f"[bold]{stage}[/] {event}{extra}")

    summary = run_pipeline(config, out, progress_fn=progress, force=force)
    h = summary["heldout"]["return"]
    chosen = summary["chosen"]
    verdict = (
      f"lambda={chosen['lam']:g}, tau={chosen['tau']:g} chosen on validation seeds"
      if chosen["correction_helps_on_validation"]
      else "no correction helped on validation seeds (lambda=0 chosen)"
    )
    tag = "" if policy_mode == "deterministic" else f" ({policy_mode} policy)"
    print(
      f"{env}/{algo}{tag}: {verdict}; held-out return {h['baseline_mean']:.2f} -> {h['treated_mean']:.2f} "
      f"({h['pct_change']:+.1f} %, paired p={h['paired_p']:.3g}); summary in {out / 'summary.md'}"
    )
