# @package _global_
# The diffusion and ACT heads on the unimodal check, by the protocol of
# multimodal_unimodal.yaml (the same rounds, labels, seeds and defaults) with the
# Gaussian head beside them for the ratio, in a table of their own. ACT predicts chunks of
# 8 actions, so each state it labels costs up to 8 expert actions (fewer near an episode's
# end): it is given about the others' expert actions (algo.labels_per_round=150, three of
# reacher's 50-step collection episodes a round, about 6.8 expert actions per state; the table
# counts both); corrective BC labels perturbed states that no trajectory continues, so there
# ACT acts one action at a time. The diffusion head trains 1200 gradient steps a round, twice
# the others' (as it trains BC twice as long; measured on run seeds 100-104, docs/defaults.md).
#
#   python scripts/train.py -m +experiment=multimodal_unimodal_diffusion_act env=reacher_hard
#   python scripts/train.py -m +experiment=multimodal_unimodal_diffusion_act env=reacher_hard policy=diffusion \
#     algo.steps_per_round=1200
#   python scripts/train.py -m +experiment=multimodal_unimodal_diffusion_act env=reacher_hard policy=act \
#     algo.labels_per_round=150
#   python scripts/train.py -m +experiment=multimodal_unimodal_diffusion_act algo=bc_corrective \
#     hydra.sweep.dir=multirun/multimodal_unimodal_diffusion_act/cartpole_swingup_bc_corrective
#   python scripts/train.py -m +experiment=multimodal_unimodal_diffusion_act algo=bc_corrective policy=diffusion \
#     algo.steps_per_round=1200 hydra.sweep.dir=multirun/multimodal_unimodal_diffusion_act/cartpole_swingup_bc_corrective
#   python scripts/train.py -m +experiment=multimodal_unimodal_diffusion_act algo=bc_corrective policy=act \
#     policy.chunk=1 hydra.sweep.dir=multirun/multimodal_unimodal_diffusion_act/cartpole_swingup_bc_corrective
#   python scripts/multimodal.py unimodal multirun/multimodal_unimodal_diffusion_act --doc docs/results.md \
#     --section multimodal-unimodal-diffusion-act
defaults:
  - multimodal_unimodal

hydra:
  sweep:
    dir: multirun/multimodal_unimodal_diffusion_act/${env.name}
  sweeper:
    params:
      policy: gaussian
      seed: 0,1,2,3,4
