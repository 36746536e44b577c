"""The pieces every resumable training loop shares: its whole state as one pytree (`LoopState`), the
jitted functions of one run (`Program`), and the Brax building blocks both PPO and SAC use (the
wrapped training env, the evaluator's unroll, the first key split)."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import flax
import jax
import jax.numpy as jnp

from c2net_jax import mesh as mesh_lib
from c2net_jax.training.options import PPOConfig, SACConfig

Metrics = dict[str, Any]


@flax.struct.dataclass
class LoopState:
  """Everything the loop carries from one epoch to the next."""

  training_state: Any  # Brax's TrainingState: params, optimiser state(s), normaliser, env_steps
  env_state: Any  # the batched, wrapped training env state
  buffer_state: Any  # SAC's replay buffer; () for PPO
  key: jax.Array  # the loop's PRNG key (Brax's `local_key`)
  eval_key: jax.Array  # the evaluator's PRNG key
  iteration: jax.Array  # int32: training epochs done


@dataclasses.dataclass(frozen=True, eq=False)
class Program:
  """The jitted pieces of one training run (built once per env and config)."""

  algo: str
  config: PPOConfig | SACConfig
  environment: Any
  make_policy: Callable[..., Any]  # Brax's make_inference_fn(network)
  network_factory: Callable[..., Any]
  num_iterations: int  # training epochs (= evaluations after the initial one)
  init: Callable[[], LoopState]  # the fresh state, before the initial evaluation
  start: Callable[[LoopState], LoopState]  # after the initial evaluation (SAC: prefill the buffer)
  epoch: Callable[[LoopState], tuple[LoopState, Metrics]]
  eval_unroll: Callable[[Any, jax.Array], Any]  # (policy params, key) -> Brax EvalMetrics
  policy_params: Callable[[Any], tuple]  # TrainingState -> the params tuple Brax checkpoints hold
  env_steps_per_epoch: int
  mesh: Any = None  # jax.sharding.Mesh the envs are split over; None: one device
  place: Callable[[LoopState], LoopState] = lambda s: s  # a host or restored state onto the mesh
  # A `portable` state -> a full one, its env states drawn anew from its own key (`redraw_key`); None
  # where a loop state cannot travel without more than its env states (SAC's replay buffer).
  redraw_envs: Callable[[LoopState], LoopState] | None = None

  def network_config(self):
    from brax.training import checkpoint as brax_checkpoint

    return brax_checkpoint.network_config(
      observation_size=self.environment.observation_size,
      action_size=self.environment.action_size,
      normalize_observations=self.config.normalize_observations,
      network_factory=self.network_factory,
    )


def assemble(
  algo: str,
  c: PPOConfig | SACConfig,
  environment: Any,
  network_factory: Callable[..., Any],
  make_policy: Callable[..., Any],
  parts: dict[str, Any],
  mesh: Any = None,
) -> Program:
  """The `Program` of `algo` from its loop functions (`parts`: init, epoch, optionally start and
  redraw_envs, policy_params, env_steps_per_epoch); epoch and start are jitted with their state donated, and the
  evaluator is Brax's.

  With a `mesh` (`c2net_jax.mesh`), the loop state lives on it: the env state's per-env arrays are
  split over its devices, everything else (params, optimiser state, replay buffer, keys) is
  replicated, and epoch and start keep that layout; XLA partitions the rest of the program."""
  init, start = parts["init"], parts.get("start")
  if mesh is None:
    place, jit_kw = (lambda s: s), {}
  else:
    shardings = state_shardings(jax.eval_shape(init), mesh, c.num_envs)
    place = functools.partial(jax.device_put, device=shardings)
    jit_kw = dict(in_shardings=(shardings,), out_shardings=shardings)
  epoch_kw = (
    {} if mesh is None else dict(jit_kw, out_shardings=(shardings, mesh_lib.replicated(mesh)))
  )
  return Program(
    algo=algo,
    config=c,
    environment=environment,
    make_policy=make_policy,
    network_factory=network_factory,
    num_iterations=num_iterations(c),
    init=lambda: place(init()),
    start=(lambda s: s) if start is None else jax.jit(start, donate_argnums=0, **jit_kw),
    epoch=jax.jit(parts["epoch"], donate_argnums=0, **epoch_kw),
    eval_unroll=make_eval_unroll(environment, c, make_policy, mesh),
    policy_params=parts["policy_params"],
    env_steps_per_epoch=parts["env_steps_per_epoch"],
    mesh=mesh,
    place=place,
    redraw_envs=None if "redraw_envs" not in parts else jax.jit(parts["redraw_envs"]),
  )


def portable(state: LoopState) -> LoopState:
  """The part of `state` that travels (`checkpoint`'s portable state): everything but the env
  states and the replay buffer, i.e. params, optimiser state, normaliser, step counter, PRNG keys
  and the epoch count."""
  return state.replace(env_state=(), buffer_state=())


def redraw_key(state: LoopState) -> jax.Array:
  """The key a portable state's env states are drawn with: a function of the loop's key and epoch
  (the loop's own key is left as it is), so resuming one portable state twice trains alike."""
  return jax.random.fold_in(jax.random.fold_in(state.key, 0x5EED), state.iteration)


def stack_seeds(programs: list[Program]) -> Program:
  """The programs of several training seeds (the same env and options but the seed) as one: their
  initial states stacked on a leading seed axis, and start, epoch and the evaluator `jax.vmap`ped
  over it, so one compiled program steps every seed's envs and updates every seed's networks. Each
  seed computes what its own program computes, up to float rounding (batched products sum in another
  order). Meant for presets whose batch leaves the device idle, such as small-batch presets on a GPU
  (`benchmarks/train_throughput.py --seeds` measures the gain)."""
  first = programs[0]
  if len(programs) < 2:
    raise ValueError("stack_seeds needs at least two programs")
  if any(p.mesh is not None for p in programs):
    raise ValueError("training seeds side by side runs on one device (no --devices)")
  if any(dataclasses.replace(p.config, seed=first.config.seed) != first.config for p in programs):
    raise ValueError("stack_seeds: the programs differ in more than their seed")

  def init() -> LoopState:
    # Seed by seed into one preallocated stack (donated, so updated in place): the peak is the stack
    # plus one seed's state, not twice the stack (a 1M-transition replay buffer is GBs per seed).
    stacked = None
    for i, p in enumerate(programs):
      state = p.init()
      stacked = _broadcast(state, len(programs)) if stacked is None else _put(stacked, state, i)
      del state
    return stacked

  return dataclasses.replace(
    first,
    init=init,
    start=jax.jit(jax.vmap(first.start), donate_argnums=0),
    epoch=jax.jit(jax.vmap(first.epoch), donate_argnums=0),
    eval_unroll=jax.jit(jax.vmap(first.eval_unroll)),
    redraw_envs=None if first.redraw_envs is None else jax.jit(jax.vmap(first.redraw_envs)),
  )


@functools.partial(jax.jit, static_argnums=1)
def _broadcast(state: LoopState, n: int) -> LoopState:
  return jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), state)


@functools.partial(jax.jit, donate_argnums=0)
def _put(stacked: LoopState, state: LoopState, i: int) -> LoopState:
  return jax.tree.map(lambda s, x: s.at[i].set(x), stacked, state)


def state_shardings(template: LoopState, mesh: Any, num_envs: int) -> LoopState:
  """The `LoopState` layout on `mesh`: the env state's arrays with a leading axis of `num_envs`
  split over the devices, every other leaf replicated."""
  rep = mesh_lib.replicated(mesh)
  return jax.tree.map(lambda _: rep, template).replace(
    env_state=mesh_lib.leading_axis_shardings(mesh, template.env_state, num_envs)
  )


def check_mesh(c: PPOConfig | SACConfig, mesh: Any, batch: int) -> None:
  """ValueError unless the training envs, the evaluation envs and the minibatch (`batch`
  samples) split evenly over the mesh's devices."""
  mesh_lib.check_split(c.num_envs, mesh, "training envs (num_envs)")
  mesh_lib.check_split(c.num_eval_envs, mesh, "evaluation envs (num_eval_envs)")
  mesh_lib.check_split(batch, mesh, "minibatch samples (batch_size)")


def check_sizes(algo: str, c: PPOConfig | SACConfig) -> None:
  """ValueError unless every count of loop config `c` fits the 32-bit integers JAX runs it with,
  and its budget makes an epoch of at most that many training steps."""
  int_max = int(jnp.iinfo(jnp.int32).max)
  for f in dataclasses.fields(c):
    v = getattr(c, f.name)
    if f.name not in ("num_timesteps", "seed") and isinstance(v, int) and v > int_max:
      raise ValueError(f"{f.name} must be an integer <= {int_max:,}, got {v:,}")
  total, epochs = trained_steps(algo, c)
  per_step = c.batch_size * c.unroll_length * c.num_minibatches if algo == "ppo" else c.num_envs
  if total // epochs // (per_step * c.action_repeat) > int_max:
    raise ValueError(
      f"num_timesteps {c.num_timesteps:,} makes epochs of more than {int_max:,} training steps; "
      "lower it (or raise num_evals)"
    )


def num_iterations(c: PPOConfig | SACConfig) -> int:
  """Training epochs: one per evaluation after the initial one, as Brax counts them."""
  return max(c.num_evals - 1, 1)


def strip_weak_type(tree: Any) -> Any:
  """As Brax's training loops do: strong dtypes, so jit traces once."""

  def f(leaf):
    leaf = jnp.asarray(leaf)
    return jnp.astype(leaf, leaf.dtype)

  return jax.tree.map(f, tree)


def initial_state(
  training_state: Any, env_state: Any, buffer_state: Any, key: jax.Array, eval_key: jax.Array
) -> LoopState:
  """The state before the first epoch, with strong dtypes and one buffer per leaf (SAC's
  target_q_params start as q_params, and a donated argument may not hold one buffer twice)."""
  state = LoopState(
    training_state=training_state,
    env_state=env_state,
    buffer_state=buffer_state,
    key=key,
    eval_key=eval_key,
    iteration=jnp.int32(0),
  )
  return jax.tree.map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype, copy=True), state)


def observation_normalizer(c: PPOConfig | SACConfig) -> Callable[[Any, Any], Any]:
  """Brax's running-statistics normaliser, or the identity when observations are not normalised."""
  from brax.training.acme import running_statistics

  return running_statistics.normalize if c.normalize_observations else (lambda x, y: x)


def wrap_env(environment: Any, config: PPOConfig | SACConfig):
  """The env as Brax trains on it (episode limit, action repeat, auto-reset, vmapped)."""
  from brax import envs as brax_envs

  return brax_envs.training.wrap(
    environment, episode_length=config.episode_length, action_repeat=config.action_repeat
  )


def make_eval_unroll(
  environment: Any, config: PPOConfig | SACConfig, make_policy: Callable[..., Any], mesh: Any = None
):
  """Brax's `acting.Evaluator` unroll as a pure function of (params, key); with a `mesh`, its envs
  are split over the devices."""
  from brax import envs as brax_envs
  from brax.training import acting

  eval_env = brax_envs.training.EvalWrapper(wrap_env(environment, config))

  def eval_unroll(params, key):
    state = mesh_lib.shard_axis(
      mesh,
      eval_env.reset(mesh_lib.shard_axis(mesh, jax.random.split(key, config.num_eval_envs), 0)),
      0,
    )
    state = acting.generate_unroll(
      eval_env,
      state,
      make_policy(params, deterministic=config.deterministic_eval),
      key,
      unroll_length=config.episode_length // config.action_repeat,
    )[0]
    return state.info["eval_metrics"]

  return jax.jit(eval_unroll)


def initial_keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Brax's first split of `key`: (global_key, local_key) of process 0."""
  global_key, local_key = jax.random.split(key)
  return global_key, jax.random.fold_in(local_key, 0)


def trained_steps(algo: str, c) -> tuple[int, int]:
  """(env steps a run of loop config `c` trains, its epochs): `num_timesteps` rounded up to whole
  epochs as the training loops count them (SAC: after its replay prefill)."""
  n = num_iterations(c)
  if algo == "ppo":
    per_step = c.batch_size * c.unroll_length * c.num_minibatches * c.action_repeat
    return n * -(-c.num_timesteps // (n * per_step)) * per_step, n
  per_step = c.action_repeat * c.num_envs
  prefill = -(-c.min_replay_size // c.num_envs) * per_step
  return prefill + n * -(-(c.num_timesteps - prefill) // (n * per_step)) * per_step, n


def planned_steps(algo: str, kwargs: dict[str, Any], env: str, num_timesteps: int) -> int:
  """The env steps a run of these Brax-style `kwargs` (or a saved config holding them under
  "brax_kwargs") trains on `env` (`trained_steps`), or `num_timesteps` where they no longer
  validate: what a progress bar counts to."""
  import envs
  from c2net_jax.training.options import make_config

  kwargs = kwargs.get("brax_kwargs", kwargs)
  try:
    c = make_config(algo, {"episode_length": envs.spec(env).episode_length, **kwargs})
  except (ValueError, TypeError):
    return num_timesteps
  return trained_steps(algo, c)[0]
