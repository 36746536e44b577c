"""`c2net evaluate` and `c2net sweep`: corrected vs uncorrected, paired, with statistics and plots."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from c2net_jax.cli.common import (
  DevicesOpt,
  EnvChunkOpt,
  ForceOpt,
  ModeOpt,
  PolicyModeOpt,
  PolicyNetworkOpt,
  RewardOpt,
  StateRefreshOpt,
  WeightingOpt,
)

# The options `evaluate` and `sweep` share, beside those of cli/common.py. Rollout options left out
# take `evaluate.rollout.EvalConfig`'s defaults, and a grid left out takes `sweep.SweepConfig`'s.
PolicyOpt = Annotated[
  str,
  typer.Option(
    "--policy",
    help="A `c2net train` run or `c2net export` baseline directory, or a Brax-saved params file "
    "(see --policy-network).",
  ),
]
NCMOpt = Annotated[str, typer.Option("--ncm", help="A `c2net fit` model directory.")]
StepOpt = Annotated[
  Optional[str], typer.Option("--step", help="Checkpoint step or snapshot fraction.")
]
StepsOpt = Annotated[int, typer.Option("--steps", help="Steps per episode.")]
EnvsOpt = Annotated[int, typer.Option("--envs", help="Paired episodes per arm.")]
HeadOpt = Annotated[
  Optional[Path],
  typer.Option(
    "--head",
    help="Mode state: take W(s) from this distilled weight head (`c2net distil`) instead of the "
    "NCM's exact reverse pass; the NCM still gives the precomputed weights.",
  ),
]
DataOpt = Annotated[
  Optional[Path],
  typer.Option(
    "--data",
    help="Transitions (`c2net collect`) to fit the linear SCM of the NCM's significant edges on; "
    "each arm then reports that causal model's state-prediction NRMSE along its own trajectories.",
  ),
]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the rollouts' initial states.")]
OutOpt = Annotated[Path, typer.Option("--out", help="Output directory.")]
SNAPSHOTS_HELP = (
  "Sweep several checkpoints of the run in one compiled call: comma-separated steps or snapshot "
  "fractions and `latest`, e.g. 0.1,0.25,0.5,latest (the run's under-converged snapshots); each is "
  "chosen on its own validation seeds. Instead of --step."
)
ARM_CHUNK_HELP = (
  "Run the arms in groups of this many, each kept under OUT/arms/ as it finishes, so the same "
  "command run again after a kill resumes at its first unfinished group (default: all at once). "
  "Not with --snapshots."
)
CONTROLS_HELP = (
  "Also sweep placebo weightings (permuted W, -W, random W with W's spread) in the same call, each "
  "choosing its own setting on validation seeds; with --data also a least-squares regression on W's "
  "graph and an NCM fitted on a random graph of the same edge counts. The summary says whether the "
  "gain is attributable to the causal weights (per snapshot, with --snapshots). Mode precomputed only."
)


def _floats(text: str) -> tuple[float, ...]:
  import math

  try:
    values = tuple(float(x) for x in text.split(","))
  except ValueError:
    raise ValueError(f"expected comma-separated numbers, got {text!r}") from None
  if not all(math.isfinite(v) for v in values):
    raise ValueError(f"expected comma-separated finite numbers, got {text!r}")
  return values


def _check_rollout_flags(
  num_envs: int, steps: int, seed: int, out: Path, force: bool, result: str
) -> None:
  """The checks `evaluate` and `sweep` make first: the rollout's sizes and seed, and that --out may
  take `result`."""
  from c2net_jax.cli.common import check_int, check_seed
  from c2net_jax.cli.outputs import check_output_dir

  check_int("--envs", num_envs, 2)
  check_int("--steps", steps)
  check_seed("--seed", seed)
  check_output_dir("--out", out, force, result)


def _snapshot_labels(snapshots: str | None, step: str | None) -> list[str] | None:
  """--snapshots "0.1,0.5,latest" -> ["0.1", "0.5", "latest"] (None without the option)."""
  if snapshots is None:
    return None
  if step is not None:
    raise ValueError("--step and --snapshots are exclusive (name the step among the snapshots)")
  labels = [x.strip() for x in snapshots.split(",") if x.strip()]
  if not labels or len(set(labels)) != len(labels):
    raise ValueError(
      f"--snapshots expects distinct comma-separated steps, fractions or 'latest', got {snapshots!r}"
    )
  return labels


def _layout(devices: int, env_chunk: int | None, num_envs: int) -> dict:
  """Sets JAX up (`setup_jax`), then `rollout_for`'s mesh (`mesh.mesh_for` of `--devices`) and env
  chunk, checked as CLI options."""
  from c2net_jax.cli.common import check_int, setup_jax
  from c2net_jax.evaluate.rollout import check_env_chunk
  from c2net_jax.mesh import check_split, mesh_for

  setup_jax()
  check_int("--devices", devices, 0)
  check_env_chunk(env_chunk, num_envs)
  mesh = mesh_for(devices)
  check_split(
    env_chunk or num_envs, mesh, "envs of a chunk (--env-chunk)" if env_chunk else "envs (--envs)"
  )
  return {"mesh": mesh, "env_chunk": env_chunk}


def _eval_config(num_envs, num_steps, mode, reward, weighting, seed, policy_mode, state_refresh):
  """`EvalConfig` of the shared rollout options (None: its default); validates before anything is
  loaded."""
  options = dict(locals())  # the options, by name
  from c2net_jax.evaluate.rollout import EvalConfig

  return EvalConfig(**{k: v for k, v in options.items() if v is not None})


def register(app: typer.Typer) -> None:
  @app.command("evaluate")
  def evaluate_command(
    policy: PolicyOpt,
    ncm: NCMOpt,
    step: StepOpt = None,
    num_envs: EnvsOpt = 4096,
    steps: StepsOpt = 1000,
    lam: Annotated[float, typer.Option("--lambda", help="Correction strength in (0, 1].")] = 0.5,
    tau: Annotated[float, typer.Option("--tau", help="Softmax temperature (> 0).")] = 1.0,
    mode: ModeOpt = None,
    reward: RewardOpt = None,
    weighting: WeightingOpt = None,
    policy_mode: PolicyModeOpt = None,
    state_refresh: StateRefreshOpt = None,
    head: HeadOpt = None,
    data: DataOpt = None,
    seed: SeedOpt = 0,
    devices: DevicesOpt = 1,
    env_chunk: EnvChunkOpt = None,
    out: OutOpt = Path("evaluation"),
    force: ForceOpt = False,
    policy_network: PolicyNetworkOpt = None,
  ) -> None:
    """One (lambda, tau) against the uncorrected policy on identical initial states."""
    from c2net_jax.cli.common import check_float

    _check_rollout_flags(num_envs, steps, seed, out, force, "evaluation.json")
    check_float("--lambda", lam)
    check_float("--tau", tau)
    layout = _layout(devices, env_chunk, num_envs)
    import jax
    from c2net_jax import distributed, identity, storage
    from c2net_jax.cli.fit_cmd import check_fit_model
    from c2net_jax.evaluate import sweep_dir
    from c2net_jax.evaluate.correct import CorrectionConfig
    from c2net_jax.evaluate.rollout import rollout_for, run_arms
    from c2net_jax.evaluate.sweep import summarize

    cfg = _eval_config(num_envs, steps, mode, reward, weighting, seed, policy_mode, state_refresh)
    mode, policy_mode = cfg.mode, cfg.policy_mode
    CorrectionConfig(mode=mode, lam=lam, tau=tau, weighting=cfg.weighting)  # validates
    check_fit_model("--ncm", ncm)
    env, policy_fn, params, fitted, source = sweep_dir.load_models(
      policy, ncm, step, policy_mode, head, mode, policy_network
    )
    scm = sweep_dir.state_model(fitted, data, env, policy)
    rollout = rollout_for(env, policy_fn, env.spec, cfg, source, scm, **layout)
    res, timing = run_arms(
      rollout,
      params,
      fitted.precomputed_weights,
      source.params if mode == "state" else None,
      [0.0, lam],
      [1.0, tau],
      jax.random.PRNGKey(seed),
    )
    summary = summarize(res, env.spec, 0, 1, rollout.windows, scm)
    summary.update(
      timing=timing,
      device=jax.devices()[0].device_kind,
      config=cfg,
      lam=lam,
      tau=tau,
      policy=policy,
      policy_mode=policy_mode,
      ncm=ncm,
      head=head,
      **identity.of_spec(env.spec),
    )
    if not distributed.is_writer():  # process 0 of a multi-process run writes the result
      return
    storage.write_json(out / "evaluation.json", summary)
    h = summary["return"]
    print(
      f"{env.spec.name} ({policy_mode} policy): return {h['baseline_mean']:.2f} -> {h['treated_mean']:.2f} "
      f"({h['pct_change']:+.1f} %), paired p={h['paired_p']:.3g}, d={h['cohens_d']:.3f}, "
      f"falls {summary['fall_rate']['baseline']:.3f} -> "
      f"{summary['fall_rate']['treated']:.3f}; {timing['env_steps_per_s']:,.0f} env steps/s -> {out}"
    )
    if "state_prediction" in summary:
      sp = summary["state_prediction"]
      print(
        f"causal model's next-state NRMSE along each arm ({sp['edges']} significant edges): "
        f"{sp['baseline']['nrmse_state']:.3f} uncorrected, {sp['treated']['nrmse_state']:.3f} corrected"
      )

  @app.command("sweep")
  def sweep_command(
    policy: PolicyOpt,
    ncm: NCMOpt,
    step: StepOpt = None,
    num_envs: EnvsOpt = 1024,
    steps: StepsOpt = 1000,
    lams: Annotated[
      Optional[str],
      typer.Option("--lambdas", help="Comma-separated lambdas (default 0.1,0.25,0.5,1)."),
    ] = None,
    taus: Annotated[
      Optional[str], typer.Option("--taus", help="Comma-separated taus (default 0.1,0.5,1,5).")
    ] = None,
    mode: ModeOpt = None,
    reward: RewardOpt = None,
    weighting: WeightingOpt = None,
    policy_mode: PolicyModeOpt = None,
    state_refresh: StateRefreshOpt = None,
    head: HeadOpt = None,
    data: DataOpt = None,
    seed: SeedOpt = 0,
    devices: DevicesOpt = 1,
    env_chunk: EnvChunkOpt = None,
    snapshots: Annotated[Optional[str], typer.Option("--snapshots", help=SNAPSHOTS_HELP)] = None,
    controls: Annotated[bool, typer.Option("--controls", help=CONTROLS_HELP)] = False,
    arm_chunk: Annotated[Optional[int], typer.Option("--arm-chunk", help=ARM_CHUNK_HELP)] = None,
    out: OutOpt = Path("sweep"),
    force: ForceOpt = False,
    policy_network: PolicyNetworkOpt = None,
  ) -> None:
    """lambda x tau grid in one compiled call; chosen on validation seeds, reported on held-out seeds."""
    from c2net_jax.cli.fit_cmd import check_fit_model

    _check_rollout_flags(num_envs, steps, seed, out, force, "sweep.json")
    if arm_chunk is not None:
      from c2net_jax.cli.common import check_int

      check_int("--arm-chunk", arm_chunk)
    layout = _layout(devices, env_chunk, num_envs)
    from c2net_jax.evaluate import sweep_dir
    from c2net_jax.evaluate.sweep import SweepConfig

    grid = {k: _floats(v) for k, v in (("lams", lams), ("taus", taus)) if v is not None}
    sweep_cfg = SweepConfig(**grid)
    cfg = _eval_config(num_envs, steps, mode, reward, weighting, seed, policy_mode, state_refresh)
    labels = _snapshot_labels(snapshots, step)
    if controls and cfg.mode != "precomputed":
      raise ValueError("--controls runs with --mode precomputed")
    check_fit_model("--ncm", ncm)
    summary_md = sweep_dir.sweep(
      out,
      policy,
      ncm,
      cfg,
      sweep_cfg,
      step=step,
      snapshots=labels,
      head=head,
      data=data,
      controls=controls,
      network=policy_network,
      progress_fn=sweep_dir.print_progress,
      arm_chunk=arm_chunk,
      **layout,
    )
    if summary_md is not None:
      print(summary_md.read_text())
