"""Hyperparameter presets of the train stage: for each (env, algo, preset), the training loop's
keyword arguments (Brax's names, see `options`), with the sources they follow."""

from __future__ import annotations

from typing import Any

ALGOS = ("ppo", "sac")

# Hyperparameters. `paper` values follow the Brax training notebook's published settings where it
# has them (humanoid PPO; hopper and walker2d SAC); the other `paper` entries adapt those settings
# (noted per entry). `smoke` budgets are CPU-sized for tests and the quick start.
_PPO_BASE = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  unroll_length=10,
  num_minibatches=8,
  num_updates_per_batch=4,
  discounting=0.97,
  learning_rate=3e-4,
  entropy_cost=1e-2,
  num_envs=64,
  batch_size=64,
  reward_scaling=1.0,
  num_eval_envs=16,
)
_SAC_BASE = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  discounting=0.99,
  learning_rate=1e-3,
  num_envs=16,
  batch_size=128,
  grad_updates_per_step=1,
  min_replay_size=1024,
  max_replay_size=100_000,
  reward_scaling=1.0,
  num_eval_envs=16,
)

# The notebook's hopper/walker2d SAC settings; each `paper` SAC entry sets its budget, batch,
# update ratio and reward scale.
_SAC_PAPER = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  discounting=0.997,
  learning_rate=6e-4,
  num_envs=128,
  max_replay_size=1_048_576,
  min_replay_size=8192,
)
# Adapted (ours), hopper and walker2d PPO: the notebook's ant/humanoid PPO settings with the
# hopper/walker budget, and the notebook's hopper/walker2d SAC discount 0.997, which values staying
# up over the whole 1000-step episode (with 0.97, an effective horizon of ~33 steps, hopper PPO
# learns to dive forward and fall).
_PPO_PAPER_LOCOMOTION = dict(
  num_timesteps=50_000_000,
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  unroll_length=20,
  num_minibatches=32,
  num_updates_per_batch=4,
  discounting=0.997,
  learning_rate=3e-4,
  entropy_cost=1e-2,
  num_envs=4096,
  batch_size=512,
  reward_scaling=10.0,
)

PRESETS: dict[tuple[str, str, str], dict[str, Any]] = {
  # causal_chain: 200-step episodes, no termination.
  ("causal_chain", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 100_000, "episode_length": 200},
  ("causal_chain", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 20_000, "episode_length": 200},
  # Hopper on CPU: ~1.2k env steps/s with 64 envs (ANCHORS), 200k steps reach ~400-500 return.
  ("hopper", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 200_000},
  ("hopper", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 30_000},
  ("walker2d", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 150_000},
  ("walker2d", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 20_000},
  ("humanoid", "ppo", "smoke"): {**_PPO_BASE, "num_timesteps": 150_000, "discounting": 0.97},
  ("humanoid", "sac", "smoke"): {**_SAC_BASE, "num_timesteps": 20_000},
  # Brax notebook: humanoid PPO.
  ("humanoid", "ppo", "paper"): dict(
    num_timesteps=50_000_000,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    unroll_length=10,
    num_minibatches=32,
    num_updates_per_batch=8,
    discounting=0.97,
    learning_rate=3e-4,
    entropy_cost=1e-3,
    num_envs=2048,
    batch_size=1024,
    reward_scaling=0.1,
  ),
  # Brax notebook: hopper SAC and walker2d SAC.
  ("hopper", "sac", "paper"): {
    **_SAC_PAPER,
    "num_timesteps": 6_553_600,
    "batch_size": 512,
    "grad_updates_per_step": 64,
    "reward_scaling": 30.0,
  },
  ("walker2d", "sac", "paper"): {
    **_SAC_PAPER,
    "num_timesteps": 7_864_320,
    "batch_size": 128,
    "grad_updates_per_step": 32,
    "reward_scaling": 5.0,
  },
  ("hopper", "ppo", "paper"): _PPO_PAPER_LOCOMOTION,
  ("walker2d", "ppo", "paper"): _PPO_PAPER_LOCOMOTION,
  # Adapted (ours): the notebook's hopper/walker2d SAC settings with discount 0.99, 256 envs and a
  # 10M budget.
  ("humanoid", "sac", "paper"): {
    **_SAC_PAPER,
    "num_timesteps": 10_000_000,
    "discounting": 0.99,
    "num_envs": 256,
    "batch_size": 512,
    "grad_updates_per_step": 32,
    "reward_scaling": 1.0,
  },
}

# `sb3`: the budget and tuned MuJoCo hyperparameters of the paper's toolkit (Stable-Baselines3 with
# rl-baselines3-zoo), adapted to Brax's PPO/SAC. Source [Z]: rl-baselines3-zoo `hyperparams/sac.yml`
# ("Mujoco Envs": 1M steps, learning_starts 10000, Humanoid 2M; every other value SB3's SAC default:
# lr 3e-4, buffer 1M, batch 256, tau 0.005, gamma 0.99, one gradient step per env step, automatic
# entropy, two layers of 256) and `hyperparams/ppo.yml` (the tuned Hopper-v4 / Walker2d-v4 /
# Humanoid-v4 entries). Adaptations, because Brax's agents are not SB3's:
# - SAC: 8 parallel envs with 8 gradient steps per env step of all eight (the zoo's ratio of one
#   update per env step; SB3 steps one env). Brax fills `min_replay_size` with the initial policy's
#   actions, where SB3 samples `learning_starts` uniform random actions. No observation normalisation,
#   as SB3's SAC.
# - PPO: Brax updates on unrolls of many envs, not on one env's 512-step rollout: 32 envs x 16-step
#   unrolls make the zoo's 512-transition minibatch (batch_size 32 unrolls x 16 steps); the zoo's
#   gamma, GAE lambda, clip range, epochs (num_updates_per_batch), entropy and value coefficients,
#   gradient clip and two layers of 256 for both networks are kept. Brax's default policy is not the
#   zoo's: swish where the zoo uses ReLU, and a tanh-squashed Gaussian whose std the network outputs
#   (about 0.7 at initialisation) where the zoo's Gaussian is unsquashed, clipped, with a
#   state-independent log std that starts at -2 (std 0.135). Hopper uses the zoo's policy
#   (`_ZOO_POLICY`): with Brax's default the same budget ended at a deterministic return of 1259 (it
#   stood still), with the zoo's at 2813, 2059 and 199 for training seeds 0, 1 and 2. Walker2d and
#   humanoid keep Brax's default, which is what their committed baselines were trained with;
#   `key=value` overrides select the zoo's policy there.
#   PPO's budget is the one that reaches the quality bar on a CPU (see the baselines' results), not
#   the zoo's 1M.
# Training-time evaluations use 16 envs (stochastic, as Brax's); the committed baselines are scored
# afterwards on >= 64 deterministic episodes.
_SAC_SB3 = dict(
  num_timesteps=1_000_000,
  episode_length=1000,
  normalize_observations=False,
  action_repeat=1,
  discounting=0.99,
  learning_rate=3e-4,
  tau=0.005,
  num_envs=8,
  grad_updates_per_step=8,
  batch_size=256,
  min_replay_size=10_000,
  max_replay_size=1_000_000,
  reward_scaling=1.0,
  hidden_layer_sizes=(256, 256),
  num_eval_envs=16,
)
_ZOO_POLICY = dict(
  activation="relu", distribution_type="normal", noise_std_type="log", init_noise_std=0.1353
)
_PPO_SB3 = dict(
  episode_length=1000,
  normalize_observations=True,
  action_repeat=1,
  num_envs=32,
  unroll_length=16,
  batch_size=32,
  num_minibatches=16,
  reward_scaling=1.0,
  num_eval_envs=16,
  policy_hidden_layer_sizes=(256, 256),
  value_hidden_layer_sizes=(256, 256),
)
PRESETS.update(
  {
    ("hopper", "sac", "sb3"): _SAC_SB3,
    ("walker2d", "sac", "sb3"): _SAC_SB3,
    ("humanoid", "sac", "sb3"): {**_SAC_SB3, "num_timesteps": 2_000_000},
    # [Z] Hopper-v4: gamma 0.999, lr 9.80828e-05, ent_coef 0.00229519, clip 0.2, n_epochs 5,
    # gae_lambda 0.99, max_grad_norm 0.7, vf_coef 0.835671; policy_kwargs log_std_init -2, ReLU.
    ("hopper", "ppo", "sb3"): {
      **_PPO_SB3,
      **_ZOO_POLICY,
      "num_timesteps": 10_000_000,
      "discounting": 0.999,
      "learning_rate": 9.80828e-05,
      "entropy_cost": 0.00229519,
      "clipping_epsilon": 0.2,
      "num_updates_per_batch": 5,
      "gae_lambda": 0.99,
      "max_grad_norm": 0.7,
      "vf_loss_coefficient": 0.835671,
    },
    # [Z] Walker2d-v4: gamma 0.99, lr 5.05041e-05, ent_coef 0.000585045, clip 0.1, n_epochs 20,
    # gae_lambda 0.95, max_grad_norm 1, vf_coef 0.871923.
    ("walker2d", "ppo", "sb3"): {
      **_PPO_SB3,
      "num_timesteps": 10_000_000,
      "discounting": 0.99,
      "learning_rate": 5.05041e-05,
      "entropy_cost": 0.000585045,
      "clipping_epsilon": 0.1,
      "num_updates_per_batch": 20,
      "gae_lambda": 0.95,
      "max_grad_norm": 1.0,
      "vf_loss_coefficient": 0.871923,
    },
    # [Z] Humanoid-v4: gamma 0.95, lr 3.56987e-05, ent_coef 0.00238306, clip 0.3, n_epochs 5,
    # gae_lambda 0.9, max_grad_norm 2, vf_coef 0.431892; minibatch 256 transitions (batch_size 16 x 16).
    ("humanoid", "ppo", "sb3"): {
      **_PPO_SB3,
      "num_timesteps": 20_000_000,
      "discounting": 0.95,
      "learning_rate": 3.56987e-05,
      "entropy_cost": 0.00238306,
      "clipping_epsilon": 0.3,
      "num_updates_per_batch": 5,
      "gae_lambda": 0.9,
      "max_grad_norm": 2.0,
      "vf_loss_coefficient": 0.431892,
      "batch_size": 16,
      "num_minibatches": 32,
    },
  }
)

# AzureLoong PPO (forward, stepping, team); episode_length is the env's (default 1000 policy steps, 20 s
# at 50 Hz). Sources: [G] the Isaac Gym setup in loongOpen/gymloong
# (`AzureLoong/gpugym/envs/Azure_Loong/Azure_Loong_config.py`, `Azure_Loong_configPPO`); [P] MuJoCo
# Playground's Brax PPO configs for humanoid joysticks (`mujoco_playground/config/
# locomotion_params.py`, `brax_ppo_config`: G1/T1 and BerkeleyHumanoid JoystickFlatTerrain).
_AZURELOONG_PPO_PAPER = dict(
  # [P] BerkeleyHumanoid 150M (G1/T1 200M); [G] runs 30,000 iterations of 4096 x 24 (2.95B), with
  # sampled commands, domain randomisation and lr 1e-5. docs/azureloong.md compares the two setups.
  num_timesteps=150_000_000,
  num_envs=4096,  # [G]
  unroll_length=24,  # [G] 24 steps per env per update
  batch_size=128,
  num_minibatches=32,  # 128 x 32 = 4096 unrolls: one per env per update, as [G]; 32 minibatches [P]
  num_updates_per_batch=4,  # [P]
  discounting=0.98,
  gae_lambda=0.95,  # [G] gamma, lambda
  # [G] trains with lr 1e-5 under rsl_rl's adaptive-KL schedule, which moves the rate every update;
  # this loop has a fixed rate (adaptive schedules are refused), and [P] trains its humanoids with
  # Brax PPO at a fixed 3e-4, so we take [P]'s.
  learning_rate=3e-4,
  entropy_cost=5e-3,
  clipping_epsilon=0.2,
  max_grad_norm=1.0,  # [P] humanoid joysticks
  normalize_observations=True,
  reward_scaling=1.0,
  action_repeat=1,  # [P]; the env acts at 50 Hz itself
  policy_hidden_layer_sizes=(256, 256, 256),
  value_hidden_layer_sizes=(256, 256, 256),  # [G] 256x3 (ELU there,
  # Brax's swish here)
)
# CPU minutes: the paper preset at 64 envs (16 x 4 = one unroll per env per update) and 61k steps;
# 16 eval envs keep each evaluation to 16k env steps.
_AZURELOONG_PPO_SMOKE = {
  **_AZURELOONG_PPO_PAPER,
  "num_timesteps": 61_440,
  "num_envs": 64,
  "batch_size": 16,
  "num_minibatches": 4,
  "num_eval_envs": 16,
}
for _env in ("azureloong_forward", "azureloong_stepping", "azureloong_team"):
  PRESETS[(_env, "ppo", "paper")] = _AZURELOONG_PPO_PAPER
  PRESETS[(_env, "ppo", "smoke")] = _AZURELOONG_PPO_SMOKE

# Training-time evaluations (Brax's evaluator: `num_eval_envs` full episodes of the stochastic
# policy) run at step 0, after every `EVAL_EVERY[preset]`-th epoch and after the last one
# (`TrainConfig.eval_every`). With the CPU-sized `smoke` budgets one evaluation costs about as many
# env steps as an epoch trains (SAC: several epochs), so `smoke` evaluates at step 0 and at the end
# of its default 10 epochs. An `sb3` epoch trains tens of times an evaluation's env steps (PPO) or
# makes one gradient update per env step (SAC), so `sb3` evaluates after every epoch. A `paper`
# evaluation is 1000 steps of 128 envs, one after another; on a GPU, which steps thousands of
# training envs at once, that sequence is a large part of a hopper or walker2d PPO epoch, so `paper`
# evaluates every other epoch.
EVAL_EVERY: dict[str, int] = {"smoke": 10, "sb3": 1, "paper": 2}


# MuJoCo Playground's DM Control Suite (`playground:<task>`, all tasks share these); the episode length
# is the task's (1000 steps). Source [MP]: Playground's tuned Brax configs for the suite
# (`mujoco_playground/config/dm_control_suite_params.py`, `brax_ppo_config` and `brax_sac_config`),
# whose per-task adjustments (100M steps for AcrobotSwingup, SwimmerSwimmer6 and WalkerRun; discount
# 0.95 for BallInCup and FingerSpin; action_repeat 4 for PendulumSwingup) are left to key=value
# overrides, as is SAC's layer-normalised Q network, which this loop does not build. `smoke` is
# `_PPO_BASE` / `_SAC_BASE` at CPU budgets (CheetahRun steps about 4k env steps/s over 64 envs on
# two CPU cores).
_PLAYGROUND_PPO_PAPER = dict(
  num_timesteps=60_000_000,
  reward_scaling=10.0,
  normalize_observations=True,
  action_repeat=1,
  unroll_length=30,
  num_minibatches=32,
  num_updates_per_batch=16,
  discounting=0.995,
  learning_rate=1e-3,
  entropy_cost=1e-2,
  num_envs=2048,
  batch_size=1024,
)
_PLAYGROUND_SAC_PAPER = dict(
  num_timesteps=5_000_000,
  reward_scaling=1.0,
  normalize_observations=True,
  action_repeat=1,
  discounting=0.99,
  learning_rate=1e-3,
  num_envs=128,
  batch_size=512,
  grad_updates_per_step=8,
  max_replay_size=1_048_576 * 4,
  min_replay_size=8192,
)
_NO_EPISODE = lambda base: {k: v for k, v in base.items() if k != "episode_length"}  # noqa: E731
PRESETS.update(
  {
    ("playground", "ppo", "smoke"): {**_NO_EPISODE(_PPO_BASE), "num_timesteps": 300_000},
    ("playground", "sac", "smoke"): {**_NO_EPISODE(_SAC_BASE), "num_timesteps": 30_000},
    ("playground", "ppo", "paper"): _PLAYGROUND_PPO_PAPER,
    ("playground", "sac", "paper"): _PLAYGROUND_SAC_PAPER,
  }
)
