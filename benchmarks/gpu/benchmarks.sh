#!/usr/bin/env bash
# Every GPU benchmark of the project in one go (each step has a time limit; the limits add up to 60 minutes).
#   benchmarks/gpu/benchmarks.sh [STEP ...]   (steps: azureloong ncm_speed state_weight_cost rollout_modes ncm_segment ncm_sizes
#                                             discover_speed env_throughput train_throughput train_seeds sac_graphs sac_envs; default all)
# Results (JSON per benchmark, log) go to $OUT, or benchmarks/results/gpu/ when OUT is unset, and
# are packed into results.tgz. A host without network access installs the
# wheels the project needs first (docs/gpu.md, Install).
# Each step has its own time limit so that one slow step cannot take the rest down with it.
set -u
cd "$(dirname "$0")/../.."
R="${OUT:-benchmarks/results/gpu}"
mkdir -p "$R"
export PYTHONUNBUFFERED=1
LOG="$R/log.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$LOG"
python3 -c "import jax; print('jax', jax.__version__, jax.devices())" 2>&1 | tee -a "$LOG"
ONLY=" $* "  # step names to run (default: all)
step() {  # step SECONDS NAME COMMAND...
  local limit=$1 name=$2; shift 2
  [ "$ONLY" = "  " ] || [[ "$ONLY" == *" $name "* ]] || return 0
  local t0=$SECONDS
  echo "=== $name (limit ${limit}s)" | tee -a "$LOG"
  timeout "$limit" "$@" 2>&1 | grep -v "Failed to import warp" | tee -a "$LOG"
  echo "=== $name: rc ${PIPESTATUS[0]} in $((SECONDS - t0)) s" | tee -a "$LOG"
}
step 150 azureloong python3 benchmarks/env_throughput_azureloong.py --batch 1024 4096 8192 --steps 100 \
  --parallel-compile 3 --out "$R/env_throughput_azureloong_gpu.json"
# 8 vmapped seeds vs one (target <= 2x), float32 and mixed precision (bfloat16 activations).
step 200 ncm_speed bash -c "python3 benchmarks/ncm_speed.py --out '$R' && python3 benchmarks/ncm_speed.py --train-dtype bfloat16 --out '$R'"
# W(s) @ m over the humanoid smoke graph, joint vs split GNN call (no MJX: ~1 min).
# On an H100, hidden 128 with one seed (three paths) takes about 120 s.
step 150 state_weight_cost python3 benchmarks/state_weight_cost.py --hidden 32 128 --seeds 1 4 --paths split batched --head 256 --states 4096 \
  --out "$R/state_weight_cost_gpu.json"
# MJX humanoid compiles take 65-180 s each on an H100 host's CPU when 4-6 compile at once
# (six programs at 4096 envs 183 s, at 1024 envs 163 s; 4 programs ~100 s). --graph: NCMs initialised
# over the humanoid smoke pipeline's graph (4,344 edges), no collect/discover/fit. --state-head: mode
# state on a distilled weight head (two layers of 256).
step 560 rollout_modes python3 benchmarks/rollout_modes.py --env humanoid --graph benchmarks/data/humanoid_smoke_graph.json \
  --envs 4096 1024 --steps 200 --state-refresh 1 10 --ncm-hidden 32 --state-head 256 --parallel-compile 5 \
  --out "$R/rollout_modes_humanoid_gpu.json"
step 100 ncm_segment python3 benchmarks/ncm_speed.py --aggregation segment --out "$R/segment"
step 170 ncm_sizes bash -c "python3 benchmarks/ncm_speed.py --hidden 64 --out '$R/h64' && python3 benchmarks/ncm_speed.py --hidden 32 --out '$R/h32'"
step 80 discover_speed python3 benchmarks/discover_speed.py --out "$R"
# --peer: Brax's own envs (backend mjx) timed in the same run; the anchors ask for >= 0.85x of them.
# 16 compiles at once take 120-150 s each on an H100 host; 6 at a time keep the step within its limit.
step 450 env_throughput python3 benchmarks/env_throughput.py --envs hopper walker2d humanoid --peer \
  --batch 4096 1024 --steps 200 --parallel-compile 6 --out "$R/env_throughput_gpu.json"
step 240 train_throughput python3 benchmarks/train_throughput.py --envs hopper walker2d humanoid --algos ppo sac \
  --preset paper --epoch-steps 1000000 --sac-epoch-steps 30000 --epochs 2 --out "$R/train_throughput_paper_gpu.json"
# The small-batch `sb3` preset alone and with 4 or 16 training seeds vmapped in one program (its 8-32
# envs leave the card mostly idle; the figure counts every seed's env steps).
step 720 train_seeds python3 benchmarks/train_throughput.py --envs walker2d humanoid --algos sac ppo \
  --preset sb3 --epoch-steps 65536 --sac-epoch-steps 2000 --epochs 2 --seeds 1 4 16 --out "$R/train_throughput_sb3_gpu.json"
# One humanoid SAC `sb3` seed without and with XLA's command buffers (CUDA graphs) extended to loops and
# conditionals, one after the other on the same card: SAC makes one small gradient update per env
# step, so its epochs wait on kernel launches.
step 480 sac_graphs env OUT="$R" bash experiments/gpu/sac_fit.sh 0 humanoid  # $R/rate_plain.json, rate_graphs.json
# Humanoid SAC `sb3` with 16 and 32 envs at the preset's one gradient update per env step
# (grad_updates_per_step = num_envs): fewer, larger env steps for the same updates.
step 300 sac_envs bash -c "python3 benchmarks/train_throughput.py --envs humanoid --algos sac --preset sb3 \
  --sac-epoch-steps 4000 --epochs 2 --set num_envs=16 grad_updates_per_step=16 --out '$R/train_throughput_sb3_sac_16envs_gpu.json' &&
  python3 benchmarks/train_throughput.py --envs humanoid --algos sac --preset sb3 --sac-epoch-steps 8000 --epochs 2 \
  --set num_envs=32 grad_updates_per_step=32 --out '$R/train_throughput_sb3_sac_32envs_gpu.json'"
(cd "$R" && tar czf results.tgz --exclude results.tgz $(ls -d ./*.json ./h64 ./h32 ./segment 2>/dev/null) log.txt)
ls -la "$R"
