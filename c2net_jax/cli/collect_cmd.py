"""`c2net collect`: transitions from a trained (or random) policy, one jitted scan over N envs."""

from __future__ import annotations

from pathlib import Path

import typer

from c2net_jax.cli.common import PolicyNetworkOpt


def register(app: typer.Typer) -> None:
  @app.command("collect")
  def collect_command(
    policy: str = typer.Option(
      ...,
      "--policy",
      help="A `c2net train` run directory, a Brax-saved params file, or 'random'.",
    ),
    env: str = typer.Option(
      None, "--env", help="Env name (required with --policy random; a Brax-saved policy's env)."
    ),
    step: str = typer.Option(
      None, "--step", help="Checkpoint step or snapshot fraction (e.g. 0.25)."
    ),
    transitions: int = typer.Option(20_000, "--transitions"),
    num_envs: int = typer.Option(64, "--envs"),
    noise: float = typer.Option(
      0.1, "--noise", help="Gaussian exploration noise added to actions."
    ),
    gamma: float = typer.Option(0.99, "--gamma", help="Discount of the Monte Carlo returns."),
    seed: int = typer.Option(0, "--seed"),
    out: Path = typer.Option(
      Path("transitions.npz"),
      "--out",
      help="Output .npz file (its config goes beside it, in <out>.config.json).",
    ),
    devices: int = typer.Option(
      1,
      "--devices",
      help="Local devices to split the envs over (0: all; the same transitions to float tolerance).",
    ),
    force: bool = typer.Option(
      False, "--force", help="Overwrite --out (and its .config.json) if they exist."
    ),
    policy_network: PolicyNetworkOpt = None,
  ) -> None:
    """Collect (s_t, a_t) -> (s_t+1, reward components) with Monte Carlo returns into an .npz."""
    from c2net_jax.cli.common import check_float, check_int, check_seed, setup_jax
    from c2net_jax.cli.outputs import check_output_file

    check_seed("--seed", seed)
    check_int("--transitions", transitions)
    check_int("--envs", num_envs)
    check_int("--devices", devices, 0)
    check_float("--noise", noise, nonnegative=True)
    check_float("--gamma", gamma, nonnegative=True)
    if gamma > 1:
      raise ValueError(f"--gamma must be in [0, 1], got {gamma!r}")
    if policy == "random" and env is None:
      raise ValueError("--policy random needs --env")
    check_output_file("--out", out, force, Path(str(out) + ".config.json"))
    from c2net_jax.collect import CollectConfig

    config = CollectConfig(
      num_transitions=transitions, num_envs=num_envs, noise_std=noise, gamma=gamma, seed=seed
    )
    setup_jax()
    import envs
    from c2net_jax.collect import collect_transitions, random_policy
    from c2net_jax import storage
    from c2net_jax.mesh import check_split, mesh_for

    mesh = mesh_for(devices)
    check_split(num_envs, mesh, "envs (--envs)")

    if policy == "random":
      e = envs.make(env)
      pol = random_policy(e.action_size)
    else:
      from c2net_jax.training.policy import load_policy, network_with_defaults, run_env

      network = network_with_defaults(policy, policy_network, env=env)
      policy_fn, params, spec = load_policy(policy, step, network=network)
      if env is not None and env != spec.name:
        raise ValueError(f"policy {policy} was trained on {spec.name}, not {env}")
      e = run_env(policy, network)  # with the env options the policy was trained with
      pol = lambda obs, key: policy_fn(params, obs, key)  # noqa: E731
    data = collect_transitions(e, pol, config, meta={"policy": policy, "step": step}, mesh=mesh)
    data.save(out)
    storage.write_json(
      Path(str(out) + ".config.json"),
      {"collect": config, "policy": policy, "step": step, "env": e.spec.name},
    )
    print(
      f"collected {len(data):,} transitions of {e.spec.name} "
      f"({data.meta['run_s']:.1f} s, compile {data.meta['compile_s']:.1f} s) -> {out}"
    )
