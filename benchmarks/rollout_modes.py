"""Env steps/s of the fused corrected rollout in modes none / precomputed / state, compile apart.

Targets: precomputed >= 0.98x and state >= 0.90x of `none`, measured in one run on one
device. The policy is a freshly initialised Brax PPO network (speed does not depend on its weights);
the NCM is fitted briefly on random-policy data through a fisherz-discovered graph, or, with `--graph`,
initialised over a stored graph (no collection, discovery or fit: ~2 minutes less on the GPU), since
only its evaluation cost matters here.

  python benchmarks/rollout_modes.py --env humanoid --envs 64 1024 4096 --steps 200
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_of, compile_all, device_name, fresh_head, fresh_ncm  # noqa: E402
from _timing import add_parallel_compile_argument, load_edge_list_graph, print_table, write_results  # noqa: E402


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--env", default="humanoid")
  p.add_argument("--envs", nargs="*", type=int, default=[64, 1024, 4096])
  p.add_argument("--steps", type=int, default=200)
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument(
    "--ncm-hidden",
    nargs="+",
    type=int,
    default=[128],
    help="NCM hidden sizes; the state modes run once per size (rows carry `ncm_hidden`)",
  )
  p.add_argument(
    "--ncm-seeds", type=int, default=1, help="NCM ensemble size (state mode evaluates every member)"
  )
  p.add_argument(
    "--state-refresh",
    nargs="*",
    type=int,
    default=[1],
    help="mode state at these refresh intervals (EvalConfig.state_refresh; 1 = every step)",
  )
  p.add_argument(
    "--graph",
    type=Path,
    default=None,
    help="an edge-list graph (e.g. benchmarks/data/humanoid_smoke_graph.json, the humanoid smoke pipeline's) "
    "for NCMs with freshly initialised params: skips the data collection, discovery and fit",
  )
  p.add_argument(
    "--state-vmap",
    action="store_true",
    help="also time mode state with the weights vmapped per env inside the step ('state[vmap]'), "
    "against the default of one batched call for all envs before it",
  )
  p.add_argument(
    "--state-head",
    nargs="*",
    type=int,
    default=[],
    help="also time mode state with a distilled weight head (c2net_jax.ncm.head) of two layers of "
    "this width ('state[head]'); its params are freshly initialised, since cost does not depend on them",
  )
  p.add_argument(
    "--sharded",
    action="store_true",
    help="also time modes none and precomputed through the device-mesh path (`--devices`: every env "
    "axis constrained over a mesh of all local devices; 'none[mesh]', 'precomputed[mesh]'); on one "
    "device its cost against the plain path is the sharding overhead",
  )
  add_parallel_compile_argument(p)
  p.add_argument("--out", default=None)
  args = p.parse_args()
  import envs
  from brax.training.acme import running_statistics
  from brax.training.agents.ppo import networks as ppo_networks
  from c2net_jax.collect import CollectConfig, collect_transitions, random_policy
  from c2net_jax.discover import DiscoverConfig, discover_graph
  from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout, rollout_for
  from c2net_jax.mesh import env_mesh
  from c2net_jax.ncm import NCMConfig, fit_ncm

  import time

  t_start = time.perf_counter()

  def log(
    msg: str,
  ) -> None:  # phase times on stdout, so a run cut off by a time limit still says where it was
    print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

  env = envs.make(args.env)
  spec = env.spec
  nets = ppo_networks.make_ppo_networks(
    spec.obs_size, spec.action_size, preprocess_observations_fn=running_statistics.normalize
  )
  key = jax.random.PRNGKey(0)
  from brax.training.acme import specs

  normalizer = running_statistics.init_state(specs.Array((spec.obs_size,), jnp.float32))
  params = (normalizer, nets.policy_network.init(key))
  make_policy = ppo_networks.make_inference_fn(nets)
  policy_fn = lambda prm, obs, k: make_policy(prm, deterministic=True)(obs, k)[0]  # noqa: E731

  fits = {}
  if (
    args.graph is not None
  ):  # speed does not depend on the NCM's params: a fresh init over a stored graph
    graph = load_edge_list_graph(args.graph)
    if (graph.n_state, graph.n_action) != (spec.obs_size, spec.action_size):
      raise SystemExit(
        f"--graph {args.graph} has {graph.n_state} states and {graph.n_action} actions; "
        f"{args.env} has {spec.obs_size} and {spec.action_size}"
      )
    for hidden in args.ncm_hidden:
      fits[hidden] = fresh_ncm(graph, NCMConfig(hidden=hidden), args.ncm_seeds)
    log(f"initialised the NCMs over {args.graph.name} ({graph.num_edges} edges)")
  else:
    data = collect_transitions(
      env, random_policy(spec.action_size), CollectConfig(num_transitions=4096, num_envs=64)
    )
    log("collected 4096 random-policy transitions")
    graph = discover_graph(data, DiscoverConfig())
    log(f"discovered {graph.num_edges} edges")
    # A random policy's short data need not show an action -> reward edge (humanoid's are quadratic or
    # pass through the next state); only the NCM's size matters here, so every action -> reward edge
    # is added to the discovered ones.
    adj = graph.adjacency.copy()
    adj[graph.n_state :, graph.n_state :] = True
    graph = dataclasses.replace(graph, adjacency=adj)
    for hidden in args.ncm_hidden:
      fits[hidden] = fit_ncm(data, graph, NCMConfig(hidden=hidden, epochs=1), seeds=args.ncm_seeds)
      log(f"fitted the NCM (hidden {hidden}, {int(graph.adjacency.sum())} edges, 1 epoch)")
  W = jnp.asarray(fits[args.ncm_hidden[0]].precomputed_weights, jnp.float32)

  device = device_name()
  state_modes = ["state" if r == 1 else f"state/{r}" for r in args.state_refresh] + (
    ["state[vmap]"] if args.state_vmap else []
  )
  # (label, NCM hidden size or None): the plain modes once, the state modes once per NCM size
  modes = [("none", None), ("precomputed", None)] + [
    (m, h) for h in args.ncm_hidden for m in state_modes
  ]
  heads = {
    w: fresh_head(spec.obs_size, spec.action_size, spec.num_rewards, w) for w in args.state_head
  }
  modes += [("state[head]", w) for w in args.state_head]
  if args.sharded:
    modes += [("none[mesh]", None), ("precomputed[mesh]", None)]
  out = Path(
    args.out
    or Path(__file__).parent
    / "results"
    / f"rollout_modes_{args.env}_{device.replace(' ', '_')}.json"
  )
  meta = dict(
    env=args.env,
    steps=args.steps,
    ncm_hidden=args.ncm_hidden if len(args.ncm_hidden) > 1 else args.ncm_hidden[0],
    ncm_seeds=args.ncm_seeds,
    ncm_graph=args.graph.name if args.graph else "fisherz, 4096 random-policy transitions",
    ncm_edges=int(graph.adjacency.sum()),
    state_head_hidden=[[w, w] for w in args.state_head],
    parallel_compile=args.parallel_compile,
    local_devices=jax.local_device_count(),
    note="every env steps all `steps` (masking after a fall does not skip physics)",
  )
  rows = []
  # One env count at a time (compile its modes together, then time them): the ratios compare modes at
  # one env count. The JSON is rewritten after every timed row.
  for n in args.envs:
    jobs = []
    for label, hidden in modes:
      fitted = heads[hidden] if label == "state[head]" else fits[hidden or args.ncm_hidden[0]]
      base = label.removesuffix("[vmap]").removesuffix("[head]").removesuffix("[mesh]")
      mode, _, refresh = base.partition("/")
      cfg = EvalConfig(num_envs=n, num_steps=args.steps, mode=mode, state_refresh=int(refresh or 1))
      if label.endswith("[vmap]"):  # the per-env VJP inside the vmapped step
        rollout = make_paired_rollout(
          env, policy_fn, spec, cfg, weight_vector_fn=fitted.weight_vector_fn
        )
      else:
        mesh = env_mesh() if label.endswith("[mesh]") else None
        rollout = rollout_for(env, policy_fn, spec, cfg, fitted, mesh=mesh)
      lams, taus = jnp.asarray([0.0 if mode == "none" else 0.5]), jnp.asarray([1.0])
      ncm_params = fitted.params if mode == "state" else None
      jobs.append((rollout, (params, W, ncm_params, lams, taus, key)))
    compiled = compile_all(jobs, args.parallel_compile)
    log(f"compiled {len(jobs)} rollouts at {n} envs ({args.parallel_compile} at a time)")
    group = []
    for (label, hidden), (_, call), (fn, compile_s) in zip(modes, jobs, compiled):
      best, _ = best_of(fn, lambda r: call[:-1] + (jax.random.PRNGKey(r),), args.repeats)
      sps = n * args.steps / best
      group.append(
        {
          "num_envs": n,
          "mode": label,
          "compile_s": compile_s,
          "run_s": best,
          "env_steps_per_s": sps,
        }
      )
      if label == "state[head]":
        group[-1]["head_hidden"] = [hidden, hidden]
      elif hidden is not None and (len(args.ncm_hidden) > 1 or heads):
        group[-1]["ncm_hidden"] = hidden
      group[-1]["ratio_vs_none"] = sps / group[0]["env_steps_per_s"]  # `none` is timed first
      print(
        f"{args.env} {n:6d} envs {label:14s} {f'h{hidden}' if hidden else '':5s} {sps:12,.0f} steps/s (compile {compile_s:.1f} s)",
        flush=True,
      )
      write_results(
        out, rows + group, **meta
      )  # after every row: a run cut off by a time limit keeps what was timed
    rows += group
  print_table(
    rows,
    "envs=num_envs; mode=mode; NCM hidden=ncm_hidden; "
    "env steps/s=env_steps_per_s:,.0f; x none=ratio_vs_none:.3f; "
    "compile s=compile_s:.1f",
  )
  print(f"device: {device}; written {out}")


if __name__ == "__main__":
  main()
