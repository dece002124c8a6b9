# tcp's defaults for sweeps on a SLURM cluster: `tcp train -m ... hydra/launcher=submitit_slurm`.
# One sbatch job array per sweep; each job is one Hydra job. Override any field on the command line, e.g.
#   hydra.launcher.partition=cpu hydra.launcher.cpus_per_task=4 hydra.launcher.mem_gb=16
# Every field of hydra-submitit-launcher's SlurmQueueConf is accepted (checked by type).
defaults:
  - tcp_submitit_slurm_schema
  - _self_

cpus_per_task: 2          # the job sizes its BLAS, torch and frame workers from this (SLURM_CPUS_PER_TASK)
mem_gb: 8                 # a default-data job peaks well under this (README, "Sweeps on a SLURM cluster")
timeout_min: 60           # the default experiment takes about 2 minutes on 2 cores
array_parallelism: 16     # at most this many jobs of the sweep run at once
tasks_per_node: 1
nodes: 1
# one BLAS/OpenMP thread per allocated CPU from the moment Python starts (tcp also caps them at run time)
setup:
  - export OMP_NUM_THREADS=$SLURM_CPUS_PER_TASK OPENBLAS_NUM_THREADS=$SLURM_CPUS_PER_TASK MKL_NUM_THREADS=$SLURM_CPUS_PER_TASK
