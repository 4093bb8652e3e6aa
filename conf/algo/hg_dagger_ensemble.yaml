# Expert-gated DAgger with the learner's uncertainty as the gate (EnsembleDAgger, Menda et al., 2019).
defaults:
  - base_hg_dagger

name: hg_dagger_ensemble
gate: ensemble
threshold: 0.05
