# hydra-submitit-launcher on SLURM with this project's defaults: each job of a multirun is
# one task of a SLURM job array, one CPU and one thread, on a shared filesystem where the
# sweep folder holds the run folders and submitit's pickles and logs. A job sent SIGTERM
# (preemption) or submitit's USR2 (signal_delay_s before the time limit) saves its state
# at the next safe point and is requeued; the requeued job resumes in its run folder
# (docs/cluster.md).
#
#   python scripts/train.py -m +experiment=bc_demos hydra/launcher=submitit_slurm hydra.launcher.partition=cpu
#
# Hydra merges this file over the plugin's schema of the same name (SlurmQueueConf), which
# refuses a key it does not know.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
# on the shared filesystem: every node reads the pickled job and writes its log there
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# the time limit of each job, in minutes (a default BC or DAgger run takes minutes on one core)
timeout_min: 120
cpus_per_task: 1
gpus_per_node: null
tasks_per_node: 1
mem_gb: 4
nodes: 1
name: ${hydra.job.name}
# the cluster's own: pass them on the command line (hydra.launcher.partition=...)
partition: null
qos: null
account: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
# submitit sends USR2 this long before the time limit: the run saves its state and submitit requeues it
signal_delay_s: 120
# requeues after a time limit (a preempted job is requeued whatever this says)
max_num_timeout: 3
additional_parameters: {}
# jobs of the array that run at once
array_parallelism: 64
# run in the batch script before srun: one thread for OpenMP and BLAS as for torch
setup:
  - export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
