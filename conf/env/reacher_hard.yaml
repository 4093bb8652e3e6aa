defaults:
  - /schema_env@_here_

name: reacher_hard
# The task's defaults (TaskSpec.defaults, justified in docs/defaults.md): its expert, how a
# learner sees its angles, where interactive rounds cut episodes. Override them like any option.
expert: scripted
angles: sincos
episode_steps: 50
