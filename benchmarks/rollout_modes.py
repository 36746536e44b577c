"""Env steps/s of the fused corrected rollout in modes none / precomputed / state, compile apart.

Targets (issue 7): precomputed >= 0.98x and state >= 0.90x of `none`, measured in one run on one
device. The policy is a freshly initialised Brax PPO network (speed does not depend on its weights);
the NCM is fitted briefly on random-policy data through a fisherz-discovered graph, since only its
evaluation cost matters here.

  python benchmarks/rollout_modes.py --env humanoid --envs 64 1024 4096 --steps 200
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--env", default="humanoid")
  p.add_argument("--envs", nargs="*", type=int, default=[64, 1024, 4096])
  p.add_argument("--steps", type=int, default=200)
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--ncm-hidden", type=int, default=128)
  p.add_argument("--out", default=None)
  args = p.parse_args()
  import c2net_jax  # noqa: F401
  import envs
  from brax.training.acme import running_statistics
  from brax.training.agents.ppo import networks as ppo_networks
  from c2net_jax.collect import CollectConfig, collect_transitions, random_policy
  from c2net_jax.discover import DiscoverConfig, discover_graph
  from c2net_jax.evaluate import EvalConfig, make_paired_rollout
  from c2net_jax.ncm import NCMConfig, fit_ncm

  env = envs.make(args.env)
  spec = env.spec
  nets = ppo_networks.make_ppo_networks(spec.obs_size, spec.action_size,
                                        preprocess_observations_fn=running_statistics.normalize)
  key = jax.random.PRNGKey(0)
  from brax.training.acme import specs
  normalizer = running_statistics.init_state(specs.Array((spec.obs_size,), jnp.float32))
  params = (normalizer, nets.policy_network.init(key))
  make_policy = ppo_networks.make_inference_fn(nets)
  policy_fn = lambda prm, obs, k: make_policy(prm, deterministic=True)(obs, k)[0]  # noqa: E731

  data = collect_transitions(env, random_policy(spec.action_size), CollectConfig(num_transitions=4096, num_envs=64))
  graph = discover_graph(data, DiscoverConfig())
  fitted = fit_ncm(data, graph, NCMConfig(hidden=args.ncm_hidden, epochs=1))
  W = jnp.asarray(fitted.precomputed_weights, jnp.float32)

  device = jax.devices()[0].device_kind
  rows = []
  for n in args.envs:
    for mode in ("none", "precomputed", "state"):
      cfg = EvalConfig(num_envs=n, num_steps=args.steps, mode=mode)
      rollout = make_paired_rollout(env, policy_fn, spec, cfg, weights_fn=fitted.weights_fn if mode == "state" else None)
      lams, taus = jnp.asarray([0.0 if mode == "none" else 0.5]), jnp.asarray([1.0])
      ncm_params = fitted.params if mode == "state" else None
      t0 = time.perf_counter()
      compiled = rollout.lower(params, W, ncm_params, lams, taus, key).compile()
      compile_s = time.perf_counter() - t0
      jax.block_until_ready(compiled(params, W, ncm_params, lams, taus, key))
      best = float("inf")
      for r in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(params, W, ncm_params, lams, taus, jax.random.PRNGKey(r + 1)))
        best = min(best, time.perf_counter() - t0)
      sps = n * args.steps / best
      rows.append({"num_envs": n, "mode": mode, "compile_s": compile_s, "run_s": best, "env_steps_per_s": sps})
      print(f"{args.env} {n:6d} envs {mode:12s} {sps:12,.0f} steps/s (compile {compile_s:.1f} s)", flush=True)
  for n in args.envs:
    base = next(r for r in rows if r["num_envs"] == n and r["mode"] == "none")["env_steps_per_s"]
    for r in rows:
      if r["num_envs"] == n:
        r["ratio_vs_none"] = r["env_steps_per_s"] / base
  out = Path(args.out or Path(__file__).parent / "results" / f"rollout_modes_{args.env}_{device.replace(' ', '_')}.json")
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps({"device": device, "jax": jax.__version__, "env": args.env, "steps": args.steps,
                             "note": "every env steps all `steps` (masking after a fall does not skip physics)",
                             "rows": rows}, indent=2) + "\n")
  print("\n| envs | mode | env steps/s | x none | compile s |\n|---|---|---|---|---|")
  for r in rows:
    print(f"| {r['num_envs']} | {r['mode']} | {r['env_steps_per_s']:,.0f} | {r['ratio_vs_none']:.3f} | {r['compile_s']:.1f} |")
  print(f"device: {device}; written {out}")


if __name__ == "__main__":
  main()
