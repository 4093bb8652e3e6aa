# @package _global_
# The regression check of the multimodal heads on unimodal tasks: DAgger with every
# head, 10 rounds of 1000 expert labels, 300 gradient steps per round (warm start),
# 3 seeds, on cartpole_swingup (250-step episodes); the reacher runs with 50-step
# episodes and 5 seeds, and corrective BC on cartpole_swingup, as below. Every head sees
# reacher's joint angles as cos and sin (the task's default; cartpole's observation
# already holds the pole angle's cosine and sine). The reacher runs use
# GELU hidden activations for every head (policy.activation=gelu): there it took `mog` from
# 0.969 to 0.995 normalized return against ReLU (5 seeds, 10 evaluation episodes), while on
# cartpole_swingup corrective BC the Gaussian head fell to about 0.3 with it.
#
#   python scripts/train.py -m +experiment=multimodal_unimodal   # DAgger on cartpole_swingup
#   python scripts/train.py -m +experiment=multimodal_unimodal env=reacher_hard algo.episode_steps=50 \
#     seed=0,1,2,3,4 train.grad_clip=1.0 policy.activation=gelu
#   python scripts/train.py -m +experiment=multimodal_unimodal algo=bc_corrective \
#     hydra.sweep.dir=multirun/multimodal_unimodal/cartpole_swingup_bc_corrective
#   python scripts/multimodal.py unimodal multirun/multimodal_unimodal --doc docs/results.md \
#     --episodes 100 --jobs 2
#
# docs/results.md's table (make multimodal-results) holds the last two sweeps: reacher_hard
# by DAgger and cartpole_swingup by corrective BC.
defaults:
  - override /algo: dagger
  - override /hydra/launcher: joblib

algo:
  rounds: 10
  labels_per_round: 1000
  episode_steps: 250
  steps_per_round: 300
  warm_start: true

train:
  progress: false
  threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/multimodal_unimodal/${env.name}
    subdir: ${policy.name}_s${seed}
  sweeper:
    params:
      policy: gaussian,mog,cvae,realnvp,svgd,autoregressive
      seed: 0,1,2
