"""The paired rollout and the sweep split over several devices (XLA's forced host devices in a child
process): the same numbers as one device to float tolerance, each device holding its share of the
envs, and a clear error when the envs do not split."""

from __future__ import annotations

import json
import os
import subprocess
import sys

_CHILD = r"""
import json, os
import jax, jax.numpy as jnp, numpy as np
import envs
from c2net_jax.evaluate.rollout import EvalConfig, make_paired_rollout
from c2net_jax.mesh import env_mesh
from c2net_jax.evaluate.sweep import SweepConfig, sweep_and_select

env = envs.make("causal_chain")
spec = env.spec
params = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (spec.obs_size, spec.action_size))
def policy(p, obs, key):
  return jnp.tanh(obs @ p)
policy.policy_mode = "deterministic"
cfg = EvalConfig(num_envs=8, num_steps=40)
W = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (spec.action_size, spec.num_rewards)))
lams, taus = jnp.asarray([0.0, 0.5, 1.0]), jnp.asarray([1.0, 1.0, 2.0])
mesh = env_mesh()
one_fn = make_paired_rollout(env, policy, spec, cfg)
four_fn = make_paired_rollout(env, policy, spec, cfg, mesh=mesh)
one = one_fn(params, W, None, lams, taus, jax.random.PRNGKey(0))
four = four_fn(params, W, None, lams, taus, jax.random.PRNGKey(0))
out = {
  "devices": len(jax.devices()),
  "max_diff": {k: float(np.max(np.abs(np.asarray(one[k], np.float64) - np.asarray(four[k], np.float64)))) for k in one},
  "scale": float(np.max(np.abs(np.asarray(one["returns"])))),
  "shards": sorted({tuple(s.data.shape) for s in four["returns"].addressable_shards}),
  "shard_devices": len({s.device for s in four["returns"].addressable_shards}),
}
grid = SweepConfig(lams=(0.5, 1.0), taus=(0.5, 2.0))
a = sweep_and_select(one_fn, spec, params, W, None, grid)
b = sweep_and_select(four_fn, spec, params, W, None, grid)
out["sweep"] = [[g["lam"], g["tau"], g["heldout_mean"]] for g in a["grid"]]
out["sweep_sharded"] = [[g["lam"], g["tau"], g["heldout_mean"]] for g in b["grid"]]
out["chosen"] = [a["chosen"]["lam"], a["chosen"]["tau"], b["chosen"]["lam"], b["chosen"]["tau"]]
chunked = make_paired_rollout(env, policy, spec, cfg, mesh=mesh, env_chunk=4)(
  params, W, None, lams, taus, jax.random.PRNGKey(0)
)
out["chunk_max_diff"] = max(
  float(np.max(np.abs(np.asarray(one[k], np.float64) - np.asarray(chunked[k], np.float64)))) for k in one
)
try:
  make_paired_rollout(env, policy, spec, EvalConfig(num_envs=6, num_steps=4), mesh=mesh)
except ValueError as e:
  out["error"] = str(e)
try:
  make_paired_rollout(env, policy, spec, cfg, mesh=mesh, env_chunk=2)
except ValueError as e:
  out["chunk_error"] = str(e)
print(json.dumps(out))
"""


def _on_four_devices(script: str) -> dict:
  """Runs `script` in a child process with 4 forced host devices; its last stdout line as JSON."""
  env = dict(os.environ)
  env["XLA_FLAGS"] = (
    env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
  ).strip()
  proc = subprocess.run(
    [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=900
  )
  assert proc.returncode == 0, proc.stderr[-3000:]
  return json.loads(proc.stdout.strip().splitlines()[-1])


def test_sharded_rollout_and_sweep_match_one_device():
  out = _on_four_devices(_CHILD)
  assert out["devices"] == 4
  # Each device holds 2 of the 8 envs of every arm (3 arms, 2 reward components).
  assert out["shards"] == [[3, 2, 2]] and out["shard_devices"] == 4
  # The same numbers up to the order of floating-point reductions.
  assert max(out["max_diff"].values()) <= 1e-5 * max(out["scale"], 1.0)
  assert out["chosen"][:2] == out["chosen"][2:]
  for a, b in zip(out["sweep"], out["sweep_sharded"]):
    assert a[:2] == b[:2] and abs(a[2] - b[2]) <= 1e-5 * max(abs(a[2]), 1.0)
  assert "do not split evenly over 4 devices" in out["error"]
  # Two chunks of 4 envs, each split over the 4 devices: the same episodes as one batch of 8.
  assert out["chunk_max_diff"] <= 1e-5 * max(out["scale"], 1.0)
  assert "2 envs of a chunk (env_chunk) do not split evenly over 4 devices" in out["chunk_error"]


def _free_port() -> int:
  import socket

  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def test_two_processes_run_one_sweep_and_process_zero_writes_it(
  tmp_path, write_untrained_run, chain_data
):
  """Two `jax.distributed` processes on localhost (CPU, gloo) run `c2net sweep` together, each
  stepping half of the envs; only process 0 writes, and its result is the single-process one."""
  from c2net_jax.discover import DiscoverConfig, discover_graph
  from c2net_jax.ncm import NCMConfig, fit_ncm

  run = write_untrained_run("causal_chain", "ppo", tmp_path / "run")
  fit_ncm(
    chain_data, discover_graph(chain_data, DiscoverConfig()), NCMConfig(hidden=8, epochs=2)
  ).save(tmp_path / "ncm")
  argv = ["--policy", str(run), "--ncm", str(tmp_path / "ncm"), "--envs", "8", "--steps", "30"]
  argv += ["--lambdas", "0.5,1", "--taus", "1"]
  cmd = [sys.executable, "-m", "c2net_jax.cli", "sweep", *argv]
  single = subprocess.run(cmd + ["--out", str(tmp_path / "one")], capture_output=True, text=True)
  assert single.returncode == 0, single.stderr[-2000:]
  port = _free_port()
  procs = []
  for i in range(2):
    env = dict(os.environ, C2NET_COORDINATOR=f"127.0.0.1:{port}", C2NET_NUM_PROCESSES="2")
    env["C2NET_PROCESS_ID"] = str(i)
    procs.append(
      subprocess.Popen(
        cmd + ["--out", str(tmp_path / f"two-{i}")],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
      )
    )
  for p in procs:
    _, err = p.communicate(timeout=900)
    assert p.returncode == 0, err[-2000:]
  assert (tmp_path / "two-0" / "sweep.json").is_file() and not (tmp_path / "two-1").exists()
  one = json.loads((tmp_path / "one" / "sweep.json").read_text())
  two = json.loads((tmp_path / "two-0" / "sweep.json").read_text())
  assert [g["lam"] for g in two["grid"]] == [g["lam"] for g in one["grid"]]
  for a, b in zip(one["grid"], two["grid"]):
    assert abs(a["heldout_mean"] - b["heldout_mean"]) <= 1e-5 * max(abs(a["heldout_mean"]), 1.0)
  assert two["heldout"]["return"]["n"] == 8


_TRAIN_CHILD = r"""
import json, tempfile
import jax, numpy as np
import envs
from c2net_jax.training import loop as train_loop
from c2net_jax.collect import CollectConfig, collect_transitions, make_rollout, random_policy
from c2net_jax.mesh import env_mesh

env = envs.make("causal_chain")
KW = {
  "ppo": dict(num_timesteps=2048, episode_length=50, num_envs=8, batch_size=8, num_minibatches=4,
              unroll_length=8, num_updates_per_batch=2, num_evals=3, num_eval_envs=8, seed=3,
              policy_hidden_layer_sizes=(16,), value_hidden_layer_sizes=(16,)),
  "sac": dict(num_timesteps=1200, episode_length=50, num_envs=8, batch_size=16, min_replay_size=64,
              grad_updates_per_step=2, num_evals=3, num_eval_envs=8, seed=3, hidden_layer_sizes=(16,)),
}
mesh = env_mesh(4)
out = {"devices": len(jax.devices())}
for algo, kw in KW.items():
  one, four = train_loop.make_program(env, algo, kw), train_loop.make_program(env, algo, kw, mesh)
  s1, s4 = train_loop.run(one), train_loop.run(four)
  a = jax.tree.leaves(jax.device_get(one.policy_params(s1.training_state)))
  b = jax.tree.leaves(jax.device_get(four.policy_params(s4.training_state)))
  leaf = jax.tree.leaves(s4.env_state)[0]
  with tempfile.TemporaryDirectory() as d:  # a checkpoint restores onto the mesh
    restored, _ = train_loop.load_checkpoint(train_loop.save_checkpoint(d, 1, four, s4), four)
  out[algo] = {
    "rel_diff": max(float(np.max(np.abs(x - y)) / max(1.0, np.max(np.abs(x)))) for x, y in zip(a, b)),
    "env_steps": [train_loop.env_steps(s1), train_loop.env_steps(s4)],
    "shards": sorted({tuple(s.data.shape) for s in leaf.addressable_shards}),
    "shard_devices": len({s.device for s in leaf.addressable_shards}),
    "restored_spec": list(jax.tree.leaves(restored.env_state)[0].sharding.spec),
    "params_spec": list(jax.tree.leaves(s4.training_state.normalizer_params)[0].sharding.spec),
  }
cfg = CollectConfig(num_transitions=400, num_envs=8)
d1 = collect_transitions(env, random_policy(env.spec.action_size), cfg)
d4 = collect_transitions(env, random_policy(env.spec.action_size), cfg, mesh=mesh)
rec = make_rollout(env, random_policy(env.spec.action_size), 8, 5, 0.1, 50, mesh)(jax.random.PRNGKey(0))
out["collect"] = {
  "max_diff": max(float(np.max(np.abs(getattr(d1, k) - getattr(d4, k)))) for k in ("obs", "action", "next_obs", "rewards")),
  "episodes_equal": bool(np.array_equal(d1.episode_id, d4.episode_id)),
  "shards": sorted({tuple(s.data.shape) for s in rec["obs"].addressable_shards}),
}
for name, kw in (("envs", dict(num_envs=6, batch_size=6)), ("batch", dict(batch_size=6, num_envs=4))):
  try:
    train_loop.make_program(env, "ppo", dict(KW["ppo"], **kw), mesh)
  except ValueError as e:
    out["error_" + name] = str(e)
print(json.dumps(out))
"""


def test_sharded_training_and_collection_match_one_device():
  """PPO and SAC trained over 4 forced host devices reach one device's params to float tolerance,
  with the env state split over the devices (also after a checkpoint round trip) and the params
  replicated; collection over the mesh gives one device's transitions."""
  out = _on_four_devices(_TRAIN_CHILD)
  assert out["devices"] == 4
  for algo in ("ppo", "sac"):
    r = out[algo]
    assert r["env_steps"][0] == r["env_steps"][1]
    assert r["rel_diff"] <= 1e-4, (algo, r["rel_diff"])
    # 8 envs over 4 devices: 2 each (causal_chain's observation has 6 entries).
    assert r["shards"] == [[2, 6]] and r["shard_devices"] == 4
    assert r["restored_spec"] == ["envs"]
    assert r["params_spec"] == []
  assert out["collect"]["max_diff"] <= 1e-5 and out["collect"]["episodes_equal"]
  assert out["collect"]["shards"] == [[5, 2, 6]]
  assert "training envs (num_envs) do not split evenly over 4 devices" in out["error_envs"]
  assert "minibatch samples (batch_size) do not split evenly over 4 devices" in out["error_batch"]
