# Collect expert demonstrations: python scripts/collect_demos.py env=reacher_easy episodes=25 out=datasets/reacher_easy
defaults:
  - base_collect
  - env: cartpole_swingup
  - expert: task
  - _self_

hydra:
  run:
    dir: outputs/collect/${now:%Y-%m-%d}/${now:%H-%M-%S}_${env.name}
  job:
    chdir: false
