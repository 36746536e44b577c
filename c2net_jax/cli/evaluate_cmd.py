"""`c2net evaluate` and `c2net sweep`: corrected vs uncorrected, paired, with statistics and plots."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from c2net_jax.cli.common import FORCE_HELP


STATE_REFRESH_HELP = (
  "Mode state: recompute the NCM weights every N steps and hold them in between "
  "(1: every step, the paper's; N divides the NCM's per-step cost by N)."
)
HEAD_HELP = (
  "Mode state: take W(s) from this distilled weight head (`c2net distil`) instead of the NCM's exact "
  "reverse pass; the NCM still gives the precomputed weights."
)
DATA_HELP = (
  "Transitions (`c2net collect`) to fit the linear SCM of the NCM's significant edges on; each arm "
  "then reports that causal model's state-prediction NRMSE along its own trajectories."
)
SNAPSHOTS_HELP = (
  "Sweep several checkpoints of the run in one compiled call: comma-separated steps or snapshot "
  "fractions and `latest`, e.g. 0.1,0.25,0.5,latest (the run's under-converged snapshots); each is "
  "chosen on its own validation seeds. Instead of --step."
)
CONTROLS_HELP = (
  "Also sweep placebo weightings (permuted W, -W, random W with W's spread) in the same call, each "
  "choosing its own setting on validation seeds; with --data also a least-squares regression on W's "
  "graph and an NCM fitted on a random graph of the same edge counts. The summary says whether the "
  "gain is attributable to the causal weights (per snapshot, with --snapshots). Mode precomputed only."
)
POLICY_MODE_HELP = (
  "deterministic (tanh of the Gaussian mean, the default) or stochastic (actions sampled from "
  "the policy distribution, as Brax's training evaluation does; all arms share the noise)."
)

POLICY_NETWORK_HELP = (
  "A Brax-saved --policy's network, over its sidecar <file>.json: key=value pairs, e.g. "
  "env=hopper,algo=sac,hidden=256x256,activation=relu,normalize=true (other keys: Brax's "
  "network_factory_kwargs; hidden sizes default to the params' own), or a JSON file of that form."
)


def _load(
  policy: str,
  ncm: str,
  step: str | None,
  policy_mode: str,
  head: Path | None = None,
  mode: str = "state",
  network: str | None = None,
):
  """(env, policy_fn, policy params, NCM, the source of mode state's W(s): the head or the NCM).

  The env is the policy's; the NCM and the head must belong to it (`identity.check`, then the
  variable names). `network`: a Brax-saved policy's --policy-network."""
  from c2net_jax import identity
  from c2net_jax.ncm import FittedNCM
  from c2net_jax.training.policy import load_policy, run_env
  from c2net_jax.ncm.head import WeightHead

  if head is not None and mode != "state":
    raise ValueError(f"--head applies to mode state only (mode is {mode!r})")
  from c2net_jax.cli.fit_cmd import check_fit_model

  check_fit_model("--ncm", ncm)
  policy_fn, params, spec = load_policy(policy, step, policy_mode=policy_mode, network=network)
  env = run_env(policy, network)  # with the env options the policy was trained with
  spec = env.spec
  fitted = FittedNCM.load(ncm)
  env_id = identity.of_spec(spec)
  identity.check(f"--ncm {ncm}", fitted.identity, f"--policy {policy}", env_id)
  if tuple(fitted.graph.action_names) != tuple(spec.action_names):
    raise ValueError(f"NCM {ncm} was fitted on other actions than the policy's env {spec.name}")
  source = fitted
  if head is not None:
    source = WeightHead.load(head)
    identity.check(f"--head {head}", source.identity, f"--policy {policy}", env_id)
    names = (
      source.meta.get("action_names", list(spec.action_names)),
      source.meta.get("reward_names", list(spec.reward_names)),
    )
    if (source.n_action, source.n_reward, len(source.s_mean)) != (
      spec.action_size,
      spec.num_rewards,
      spec.obs_size,
    ) or names != (list(spec.action_names), list(spec.reward_names)):
      raise ValueError(f"weight head {head} does not fit {spec.name}'s states, actions and rewards")
  return env, policy_fn, params, fitted, source


def _state_model(fitted, data: Path | None, env, policy: str):
  """The linear SCM of the NCM's significant edges fitted on `data` (None without --data), which
  must be transitions of the policy's env (`identity.check`) over the NCM's variables."""
  if data is None:
    return None
  from c2net_jax import identity
  from c2net_jax.data import Transitions
  from c2net_jax.ncm.evaluation import significant_scm

  transitions = Transitions.load(data)
  identity.check(
    f"--data {data}", transitions.identity, f"--policy {policy}", identity.of_spec(env.spec)
  )
  return significant_scm(fitted, transitions)


def _floats(text: str) -> tuple[float, ...]:
  import math

  try:
    values = tuple(float(x) for x in text.split(","))
  except ValueError:
    raise ValueError(f"expected comma-separated numbers, got {text!r}") from None
  if not all(math.isfinite(v) for v in values):
    raise ValueError(f"expected comma-separated finite numbers, got {text!r}")
  return values


def _check_rollout_flags(num_envs: int, steps: int, seed: int) -> None:
  from c2net_jax.cli.common import check_int, check_seed

  check_int("--envs", num_envs, 2)
  check_int("--steps", steps)
  check_seed("--seed", seed)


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


def _step_of(label: str) -> str | None:
  return None if label == "latest" else label


def _write_sweep(out: Path, result, rollout, cfg, sweep_cfg, head, spec) -> bool:
  """Writes OUT/sweep.json (the result with its configs and env identity); False, writing nothing,
  on a process of a multi-process run other than the writer."""
  from c2net_jax import distributed, identity

  result["num_steps"] = rollout.num_steps
  if not distributed.is_writer():
    return False
  from c2net_jax.evaluate.sweep import write_result

  write_result(
    out / "sweep.json",
    {**result, "config": cfg, "sweep_config": sweep_cfg, "head": head, **identity.of_spec(spec)},
  )
  return True


def _sweep_progress(event: str, info: dict) -> None:
  """One line on stderr as each seed set of a sweep ends (a large CPU sweep runs for hours)."""
  print(
    f"[sweep] {info['seeds']} seeds done: {info['arms']} arms, compile {info['compile_s']:.1f} s, "
    f"run {info['run_s']:.1f} s ({info['env_steps_per_s']:,.0f} env steps/s)",
    file=sys.stderr,
    flush=True,
  )


def _sweep_snapshots(
  policy,
  labels,
  first_params,
  env,
  policy_mode,
  rollout,
  fitted,
  source,
  mode,
  sweep_cfg,
  scm,
  cfg,
  head,
  out: Path,
  weightings=None,
) -> None:
  """`c2net sweep --snapshots`: every snapshot's grid in one compiled call (`sweep.sweep_snapshots`),
  and every control weighting's with it when `weightings` is given
  (`controls.sweep_snapshots_with_controls`)."""
  from c2net_jax.evaluate import controls as controls_lib
  from c2net_jax.report import markdown, figures
  from c2net_jax import storage
  from c2net_jax.evaluate.sweep import sweep_snapshots
  from c2net_jax.training.policy import load_policy, resolve_step

  steps = [resolve_step(policy, _step_of(label)) for label in labels]
  if len(set(steps)) != len(steps):
    raise ValueError(
      f"--snapshots {','.join(labels)} name the same checkpoint twice (steps {steps})"
    )
  params = [first_params] + [
    load_policy(policy, _step_of(label), expect_spec=env.spec, policy_mode=policy_mode)[1]
    for label in labels[1:]
  ]
  if weightings is None:
    result = sweep_snapshots(
      rollout,
      env.spec,
      params,
      labels,
      fitted.precomputed_weights,
      source.params if mode == "state" else None,
      sweep_cfg,
      state_model=scm,
      progress_fn=_sweep_progress,
    )
  else:
    result = controls_lib.sweep_snapshots_with_controls(
      rollout,
      env.spec,
      params,
      labels,
      fitted.precomputed_weights,
      sweep_cfg,
      weightings,
      scm,
      progress_fn=_sweep_progress,
    )
  for snap, step in zip(result["snapshots"], steps):
    snap["step"] = step
  if not _write_sweep(out, result, rollout, cfg, sweep_cfg, head, env.spec):
    return
  figures.plot_bars(
    [{"label": s["label"], "return": s["heldout"]["return"]} for s in result["snapshots"]],
    out / "raw_vs_corrected.png",
  )
  for s in result["snapshots"]:
    figures.plot_heatmap(s["grid"], out / f"lambda_tau_heatmap_{s['label']}.png")
  text = markdown.snapshots_markdown(f"C2-Net sweep over snapshots of {env.spec.name}", result)
  for s in result["snapshots"] if weightings is not None else []:
    text += "\n" + markdown.controls_markdown(s, f"Placebo controls, snapshot {s['label']}")
  storage.write_text(out / "summary.md", text)
  print((out / "summary.md").read_text())


# The options `evaluate` and `sweep` share, declared once. Rollout options left out take
# `evaluate.EvalConfig`'s defaults, and a grid left out takes `sweep.SweepConfig`'s.
PolicyOpt = Annotated[
  str,
  typer.Option(
    "--policy",
    help="A `c2net train` run or `c2net export` baseline directory, or a Brax-saved params file "
    "(see --policy-network).",
  ),
]
PolicyNetworkOpt = Annotated[
  Optional[str], typer.Option("--policy-network", help=POLICY_NETWORK_HELP)
]
NCMOpt = Annotated[str, typer.Option("--ncm", help="A `c2net fit` model directory.")]
StepOpt = Annotated[
  Optional[str], typer.Option("--step", help="Checkpoint step or snapshot fraction.")
]
StepsOpt = Annotated[int, typer.Option("--steps", help="Steps per episode.")]
ModeOpt = Annotated[
  Optional[str], typer.Option("--mode", help="precomputed (the default) or state.")
]
RewardOpt = Annotated[
  Optional[str],
  typer.Option(
    "--reward", help="Reward variable to correct for: total (the default) or a component."
  ),
]
WeightingOpt = Annotated[
  Optional[str],
  typer.Option(
    "--weighting",
    help="effect (c = W m, the paper's reading; the default), aligned (sign(a) W m) or gain "
    "(a W m: the derivative of the predicted return w.r.t. each log-gain).",
  ),
]
PolicyModeOpt = Annotated[Optional[str], typer.Option("--policy-mode", help=POLICY_MODE_HELP)]
StateRefreshOpt = Annotated[Optional[int], typer.Option("--state-refresh", help=STATE_REFRESH_HELP)]
HeadOpt = Annotated[Optional[Path], typer.Option("--head", help=HEAD_HELP)]
DataOpt = Annotated[Optional[Path], typer.Option("--data", help=DATA_HELP)]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the rollouts' initial states.")]
ForceOpt = Annotated[bool, typer.Option("--force", help=FORCE_HELP)]
DevicesOpt = Annotated[
  int,
  typer.Option(
    "--devices",
    help="Local devices to split the envs over (0: all; the same numbers to float tolerance).",
  ),
]


EnvChunkOpt = Annotated[
  Optional[int],
  typer.Option(
    "--env-chunk",
    help="Step the envs of each arm in sequential chunks of this many (a divisor of --envs), for "
    "batches too large for device memory at once; the same episodes up to float rounding.",
  ),
]


def _layout(devices: int, env_chunk: int | None, num_envs: int) -> dict:
  """`rollout_for`'s mesh (`mesh.mesh_for` of `--devices`) and env chunk, checked as CLI options."""
  from c2net_jax.cli.common import check_int
  from c2net_jax.evaluate.rollout import check_env_chunk
  from c2net_jax.mesh import check_split, mesh_for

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
  from c2net_jax.evaluate.rollout import EvalConfig

  options = dict(
    num_envs=num_envs,
    num_steps=num_steps,
    mode=mode,
    reward=reward,
    weighting=weighting,
    seed=seed,
    policy_mode=policy_mode,
    state_refresh=state_refresh,
  )
  return EvalConfig(**{k: v for k, v in options.items() if v is not None})


def register(app: typer.Typer) -> None:
  @app.command("evaluate")
  def evaluate_command(
    policy: PolicyOpt,
    ncm: NCMOpt,
    step: StepOpt = None,
    num_envs: Annotated[int, typer.Option("--envs", help="Paired episodes per arm.")] = 4096,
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
    out: Annotated[Path, typer.Option("--out")] = Path("evaluation"),
    force: ForceOpt = False,
    policy_network: PolicyNetworkOpt = None,
  ) -> None:
    """One (lambda, tau) against the uncorrected policy on identical initial states."""
    from c2net_jax.cli.common import check_float, check_output_dir, setup_jax

    _check_rollout_flags(num_envs, steps, seed)
    check_output_dir("--out", out, force, "evaluation.json")
    check_float("--lambda", lam)
    check_float("--tau", tau)
    setup_jax()
    layout = _layout(devices, env_chunk, num_envs)
    import jax
    from c2net_jax import distributed, identity, storage
    from c2net_jax.evaluate.correct import CorrectionConfig
    from c2net_jax.evaluate.rollout import rollout_for, run_arms
    from c2net_jax.evaluate.sweep import summarize

    cfg = _eval_config(num_envs, steps, mode, reward, weighting, seed, policy_mode, state_refresh)
    mode, policy_mode = cfg.mode, cfg.policy_mode
    CorrectionConfig(mode=mode, lam=lam, tau=tau, weighting=cfg.weighting)  # validates
    env, policy_fn, params, fitted, source = _load(
      policy, ncm, step, policy_mode, head, mode, policy_network
    )
    scm = _state_model(fitted, data, env, policy)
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
    num_envs: Annotated[int, typer.Option("--envs", help="Paired episodes per arm.")] = 1024,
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
    out: Annotated[Path, typer.Option("--out")] = Path("sweep"),
    force: ForceOpt = False,
    policy_network: PolicyNetworkOpt = None,
  ) -> None:
    """lambda x tau grid in one compiled call; chosen on validation seeds, reported on held-out seeds."""
    from c2net_jax.cli.common import check_output_dir, setup_jax

    _check_rollout_flags(num_envs, steps, seed)
    check_output_dir("--out", out, force, "sweep.json")
    setup_jax()
    layout = _layout(devices, env_chunk, num_envs)
    from c2net_jax.report import markdown, figures
    from c2net_jax import storage
    from c2net_jax.evaluate.rollout import rollout_for
    from c2net_jax.evaluate.sweep import SweepConfig, sweep_and_select

    grid = {k: _floats(v) for k, v in (("lams", lams), ("taus", taus)) if v is not None}
    sweep_cfg = SweepConfig(**grid)
    cfg = _eval_config(num_envs, steps, mode, reward, weighting, seed, policy_mode, state_refresh)
    mode, policy_mode = cfg.mode, cfg.policy_mode
    labels = _snapshot_labels(snapshots, step)
    if controls and mode != "precomputed":
      raise ValueError("--controls runs with --mode precomputed")
    env, policy_fn, params, fitted, source = _load(
      policy, ncm, _step_of(labels[0]) if labels else step, policy_mode, head, mode, policy_network
    )
    scm = _state_model(fitted, data, env, policy)
    rollout = rollout_for(env, policy_fn, env.spec, cfg, source, scm, **layout)
    weightings = None
    if controls:
      from c2net_jax.evaluate import controls as controls_lib

      weightings = controls_lib.control_weights(fitted.precomputed_weights, seed=seed)
      if data is not None:
        from c2net_jax.data import Transitions

        weightings += controls_lib.data_controls(fitted, Transitions.load(data), seed=seed)
    if labels:
      _sweep_snapshots(
        policy,
        labels,
        params,
        env,
        policy_mode,
        rollout,
        fitted,
        source,
        mode,
        sweep_cfg,
        scm,
        cfg,
        head,
        out,
        weightings,
      )
      return
    if controls:
      result = controls_lib.as_sweep_result(
        controls_lib.sweep_with_controls(
          rollout,
          env.spec,
          params,
          fitted.precomputed_weights,
          sweep_cfg,
          weightings,
          state_model=scm,
          progress_fn=_sweep_progress,
        )
      )
    else:
      result = sweep_and_select(
        rollout,
        env.spec,
        params,
        fitted.precomputed_weights,
        source.params if mode == "state" else None,
        sweep_cfg,
        state_model=scm,
        progress_fn=_sweep_progress,
      )
    if not _write_sweep(out, result, rollout, cfg, sweep_cfg, head, env.spec):
      return
    figures.plot_heatmap(result["grid"], out / "lambda_tau_heatmap.png")
    figures.plot_reward_curves(result, out / "reward_curves.png")
    figures.plot_fall_hist(result, out / "fall_times.png", rollout.num_steps)
    text = markdown.summary_markdown(f"C2-Net sweep on {env.spec.name}", result)
    if controls:
      text += "\n" + markdown.controls_markdown(result)
    storage.write_text(out / "summary.md", text)
    print((out / "summary.md").read_text())
