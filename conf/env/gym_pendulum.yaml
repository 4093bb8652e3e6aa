defaults:
  - /schema_env@_here_

name: gym_pendulum
# The task's defaults (TaskSpec.defaults, justified in docs/defaults.md): its expert, how a
# learner sees its angles, where interactive rounds cut episodes. Override them like any option.
expert: scripted
angles: raw
episode_steps: 200
