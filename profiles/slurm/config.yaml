# Slurm profile (snakemake-executor-plugin-slurm). Use it as the *workflow* profile, so that it
# replaces profiles/default instead of being overridden by it:
#   snakemake --workflow-profile profiles/slurm
# See docs/cluster.md for resources, GPUs and running very many targets.
executor: slurm
jobs: 100                 # at most 100 Slurm jobs queued or running at once
max-jobs-per-second: 10   # be gentle with slurmctld
latency-wait: 60          # shared filesystems (NFS, Lustre) may show outputs late on the submit host
rerun-incomplete: true
retries: 2                # a failed job is resubmitted twice (node failures, preemption)
keep-going: true
printshellcmds: true
show-failed-logs: true
# The plugin's first sacct poll waits this long after a submission, and the wait resets to it
# whenever a job finished (it grows by 10 s per poll otherwise, up to 180 s). Its default of 40 s
# cost each level of our chains of short jobs 40 s on a real cluster; 10 s is still one sacct call
# per 10 s for the whole run.
slurm-init-seconds-before-status-checks: 10
# Job states from squeue, not sacct: sacct reports a job cancelled with scancel as "CANCELLED by
# <uid>", which the plugin (2.8.0) does not recognise, so it would wait for that job forever. squeue
# sees finished jobs for MinJobAge (Slurm's default 300 s, above the plugin's longest poll interval,
# 180 s); the plugin goes back to sacct by itself where MinJobAge is shorter than three intervals.
slurm-status-command: squeue

# Every rule declares threads, mem_mb and runtime (minutes); these defaults only cover rules that
# do not. cpus_per_task follows the rule's threads (the rule passes the same number to `--threads`).
default-resources:
  mem_mb: 2000
  runtime: 30
  cpus_per_task: threads
  # Fill in for your cluster. On the command line, --default-resources replaces this whole list,
  # so repeat the three entries above there: --default-resources mem_mb=2000 runtime=30
  # cpus_per_task=threads slurm_partition=cpu slurm_account=my_project
  # slurm_partition: "cpu"
  # slurm_account: "my_project"

# GPU jobs: with `preset: paper`, rule train, and rule features with a dino or diff3f backend (and
# its copies features_augmented and scene_features), declare gpu=1, which the plugin turns into
# `sbatch --gpus=1`; with the cpu preset they declare gpu=0 and ask for none. Uncomment the block
# below (drop one "# " per line) to send them to a GPU partition and GPU model of your cluster.
# Keep it commented on the cpu preset: a gpu_model next to gpu=0 would ask for `--gpus=<model>:0`.
# set-resources:
#   train:
#     slurm_partition: "gpu"
#     gpu_model: "a100"
#   features:
#     slurm_partition: "gpu"
#     gpu_model: "a100"
#   features_augmented:
#     slurm_partition: "gpu"
#     gpu_model: "a100"
#   scene_features:
#     slurm_partition: "gpu"
#     gpu_model: "a100"
