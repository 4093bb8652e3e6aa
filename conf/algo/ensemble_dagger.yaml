# EnsembleDAgger (Menda et al., 2019): an ensemble of heads drives while it is sure and close to the
# expert, the expert otherwise; every visited state is labelled and aggregated, as in DAgger.
defaults:
  - /schema_algo_ensemble_dagger@_here_

name: ensemble_dagger
