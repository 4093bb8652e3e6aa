# @package _global_
# The diffusion and ACT heads on the bimodal obstacle task, by the protocol of the
# multimodal study (multimodal.yaml: the same demonstrations, gradient steps, seeds 0-9
# and evaluation), in a table of their own beside it.
#
#   python scripts/train.py -m +experiment=multimodal_diffusion_act
#   python scripts/multimodal.py obstacle multirun/multimodal_diffusion_act --doc docs/results.md \
#     --section multimodal-obstacle-diffusion-act
defaults:
  - multimodal

hydra:
  sweep:
    dir: multirun/multimodal_diffusion_act
  sweeper:
    params:
      policy: diffusion,act
      data.num_demos: 20,10
      seed: 0,1,2,3,4,5,6,7,8,9
