defaults:
  - /schema_env@_here_

name: pendulum_swingup
# The task's defaults (TaskSpec.defaults, justified in docs/defaults.md): its expert, how a
# learner sees its angles, where interactive rounds cut episodes. Override them like any option.
expert: scripted
angles: raw
episode_steps: 250
