# tcp's defaults for submitit's local executor (a laptop, or a test of a cluster set-up without a cluster):
# `tcp train -m ... hydra/launcher=submitit_local`. Each Hydra job is a process of its own, started and
# watched the way the SLURM executor does it; all jobs start at once.
defaults:
  - tcp_submitit_local_schema
  - _self_

cpus_per_task: 1          # threads per job: tcp passes this to each job as TCP_JOB_CPUS (nothing enforces it)
timeout_min: 60
