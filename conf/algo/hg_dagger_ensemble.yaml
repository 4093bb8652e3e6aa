# Expert-gated DAgger with the learner's uncertainty as the gate (EnsembleDAgger, Menda et al., 2019).
defaults:
  - /schema_algo_hg_dagger@_here_

name: hg_dagger_ensemble
gate: ensemble
threshold: 0.05
