# hydra-submitit-launcher's local executor with this project's defaults: each job of a
# multirun runs in its own process on this machine, as submitit runs it on a SLURM node
# (its pickles and logs under the sweep folder, its preemption signal, its requeue), all
# jobs at once. For trying a cluster sweep's jobs here; joblib stays the launcher of
# sweeps on one machine (docs/cluster.md).
#
#   python scripts/train.py -m hydra/launcher=submitit_local env=cartpole_balance seed=0,1
#
# Hydra merges this file over the plugin's schema of the same name (LocalQueueConf), which
# refuses a key it does not know.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
# submitit's pickles and logs of each job (%j: its id), in the sweep folder beside the run folders
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# minutes before the job is sent submitit's signal (USR2), saves its state and is requeued
timeout_min: 60
# one core per job: a run trains with one torch thread (train.threads=1)
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 4
nodes: 1
name: ${hydra.job.name}
