# hydra-joblib-launcher with this project's defaults: the launcher of sweeps on one
# machine (the presets choose it), 2 jobs at a time, each training with one thread
# (train.threads=1), for the 2-core machines the tables were made on; on more cores,
# hydra.launcher.n_jobs=<cores>. On a cluster the presets run through submitit_slurm
# instead (docs/cluster.md), which has no n_jobs: the scheduler places the jobs.
#
# Hydra merges this file over the plugin's schema of the same name (JobLibLauncherConf),
# which refuses a key it does not know.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2
