#!/usr/bin/env bash
# GPU work as background jobs that share one warm GPU host.
#   experiments/gpu/jobs.sh start TRAIN_LIMIT_S [JOB ...]   start the jobs (default: smoke ppo sac)
#   experiments/gpu/jobs.sh collect WAIT_S                   wait for them, then export to $OUT/bg
# Jobs:
#   smoke  the six MJX smoke runs (from gpu_carry/smoke-runs.tgz, packed with pack_runs.py, each fit
#          stage holding scm.npz) re-evaluated at 4096 envs: experiments/results/smoke/gpu-4096-mjx/
#          (hopper/walker2d and humanoid side by side: about 4 min on an H100 of their own)
#   smoke-train  the same matrix with the smoke policies trained on the GPU host (nothing carried; all
#          six pipelines run there, one process per env): experiments/results/smoke/gpu-4096-mjx-gpu-trained/
#   ppo    `paper` PPO on hopper, walker2d, humanoid, azureloong_forward (one after another; an unfinished
#          run is packed with its newest checkpoint and resumes from gpu_carry/train-*-paper.tgz)
#   sac    `paper` SAC on walker2d, hopper, humanoid (a SAC run must finish on the host it started on:
#          its replay buffer is too large to copy around)
#   sb3-sac  `sb3` SAC (the zoo's 1M steps, one gradient step per env step) on hopper, walker2d, humanoid:
#          about 2 h of a 2-core CPU per million updates. Its 8 envs leave a GPU idle between small
#          kernels; five `sb3` trainings on one H100 had each
#          finished only its compile and initial evaluation after 8 minutes
#   sb3-ppo  `sb3` PPO on walker2d and humanoid (humanoid's 20M steps are hours of CPU)
#   sb3-seeds  training seeds 1 and 2 of the `sb3` baselines that have one seed: SAC on hopper and
#          walker2d (one job each, sb3-sac-ENV-sS; they must finish on this host) and walker2d PPO
#          (sb3-ppo-walker2d-sS, resumable from gpu_carry/)
#   smoke-seeds  `experiments/seed_replication.py` on walker2d and humanoid x PPO and SAC, smoke preset,
#          seeds 0-4 (one job each, seeds-ENV-ALGO; on a 2-core CPU a walker2d seed with its controls
#          takes over an hour): tables under runs/bg/smoke-seeds-out/, exported in logs.tgz; their
#          seeds.json files go to experiments/results/seeds/ (then `--tabulate-only` there)
# Results come back as at most 8 files; `collect` packs the logs into one and copies each result archive.
# Timings of jobs that share the card are not benchmarks (train_throughput and benchmarks.sh are).
set -u
cd "$(dirname "$0")/../.."
G=experiments/gpu
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false JAX_DEFAULT_MATMUL_PRECISION=highest MPLBACKEND=Agg
cmd=${1:?start|collect}; shift
case "$cmd" in
  start)
    limit=${1:?train limit seconds}; shift
    jobs=${*:-smoke ppo sac}
    for job in $jobs; do
      case "$job" in
        smoke) bash $G/bg.sh start smoke bash -c "export RUNS=smoke-mjx LABEL=gpu-4096-mjx OUT=runs/bg/smoke-out;
                 [ -d runs/smoke-mjx ] || tar xzf gpu_carry/smoke-runs.tgz -C runs || exit 1;
                 ENVS='hopper walker2d' bash $G/smoke_matrix_gpu.sh 700 & ENVS=humanoid SET=ncm.hidden=32 bash $G/smoke_matrix_gpu.sh 600; wait";;
        smoke-train) bash $G/bg.sh start smoke-train bash -c "export TRAIN=1 RUNS=smoke-gpu LABEL=gpu-4096-mjx-gpu-trained OUT=runs/bg/smoke-train-out;
                 ENVS=hopper bash $G/smoke_matrix_gpu.sh 1500 & ENVS=walker2d bash $G/smoke_matrix_gpu.sh 1500 &
                 ENVS=humanoid SET=ncm.hidden=32 bash $G/smoke_matrix_gpu.sh 1500; wait";;
        ppo) bash $G/bg.sh start ppo env OUT=runs/bg/ppo-out bash $G/train_paper.sh "$limit" \
               hopper/ppo walker2d/ppo humanoid/ppo azureloong_forward/ppo;;
        sac) bash $G/bg.sh start sac env OUT=runs/bg/sac-out bash $G/train_paper.sh "$limit" \
               walker2d/sac hopper/sac humanoid/sac;;
        sb3-sac) bash $G/bg.sh start sb3-sac env OUT=runs/bg/sb3-sac-out PRESET=sb3 NUM_EVALS=21 bash $G/train_paper.sh "$limit" \
               hopper/sac walker2d/sac humanoid/sac;;
        sb3-ppo) bash $G/bg.sh start sb3-ppo env OUT=runs/bg/sb3-ppo-out PRESET=sb3 NUM_EVALS=21 bash $G/train_paper.sh "$limit" \
               walker2d/ppo humanoid/ppo;;
        sb3-seeds) for seed in 1 2; do
                 for e in hopper walker2d; do
                   bash $G/bg.sh start sb3-sac-$e-s$seed env OUT=runs/bg/sb3-sac-$e-s$seed-out PRESET=sb3 NUM_EVALS=21 \
                     SEED=$seed bash $G/train_paper.sh "$limit" $e/sac
                 done
                 bash $G/bg.sh start sb3-ppo-walker2d-s$seed env OUT=runs/bg/sb3-ppo-walker2d-s$seed-out PRESET=sb3 \
                   NUM_EVALS=21 SEED=$seed bash $G/train_paper.sh "$limit" walker2d/ppo
               done;;
        smoke-seeds) for e in walker2d humanoid; do for a in ppo sac; do
                 bash $G/bg.sh start seeds-$e-$a timeout "$limit" python3 experiments/seed_replication.py --envs $e \
                   --algos $a --preset smoke --seeds 0 1 2 3 4 --runs runs/seeds --results runs/bg/smoke-seeds-out
               done; done;;
        *) echo "jobs.sh: unknown job $job (smoke smoke-train ppo sac sb3-sac sb3-ppo sb3-seeds smoke-seeds)" >&2; exit 2;;
      esac
    done;;
  collect)
    # Every job started on this host unless JOBS names some.
    jobs=${JOBS:-$(ls runs/bg/*.pid 2>/dev/null | xargs -r -n1 basename | sed 's/\.pid$//')}
    bash $G/bg.sh wait "${1:?wait seconds}" $jobs
    bash $G/bg.sh show $jobs
    bash $G/bg.sh export "${OUT:-runs/gpu-out}/bg";;
  *) echo "jobs.sh: unknown command $cmd (start|collect)" >&2; exit 2;;
esac
