# @package _global_
# The regression check of the multimodal heads on unimodal tasks: DAgger with every
# head, 10 rounds of 1000 expert labels, 5 seeds, the library's defaults otherwise, on
# cartpole_swingup and, as below, reacher_hard; corrective BC on cartpole_swingup.
#
#   python scripts/train.py -m +experiment=multimodal_unimodal   # DAgger on cartpole_swingup
#   python scripts/train.py -m +experiment=multimodal_unimodal env=reacher_hard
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

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/multimodal_unimodal/${env.name}
    subdir: ${policy.name}_s${seed}
  sweeper:
    params:
      policy: gaussian,mog,cvae,realnvp,svgd,autoregressive
      seed: 0,1,2,3,4
