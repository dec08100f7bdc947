# Snakemake profile for a Slurm cluster (snakemake-executor-plugin-slurm, the optional
# "slurm" extra: pip install -e ".[slurm]"). Use it from the repository root:
#
#   snakemake --profile profiles/slurm all
#
# Each job is submitted with sbatch, sized by its rule's threads and resources (mem_mb ->
# --mem, runtime -> -t minutes, threads -> --cpus-per-task, gpu -> --gpus). Override any of
# them here or on the command line (--set-resources rule:key=value), never in the rules.
executor: slurm
jobs: 100                 # jobs queued or running at once
latency-wait: 60          # seconds to wait for outputs to appear on the shared filesystem
rerun-incomplete: true
printshellcmds: true
keep-going: true
# Without Slurm accounting (slurmdbd) sacct fails, and the plugin's default status check
# would wait forever: ask squeue instead. With accounting, drop this line.
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 20
slurm-logdir: results/logs/slurm   # sbatch output of each job (Snakemake logs stay in results/logs)
default-resources:
  # slurm_account: my_account      # your cluster's account (sacctmgr show assoc user=$USER)
  # slurm_partition: cpu           # the partition of CPU jobs
  mem_mb: 2000
  runtime: 60
# GPU nodes: ask for one GPU where CUDA helps (device: auto then uses it), e.g.
# set-resources:
#   train_embedding:
#     gpu: 1
#     slurm_partition: gpu
#   embed_features: {gpu: 1, slurm_partition: gpu}
#   embed_detections: {gpu: 1, slurm_partition: gpu}
#   train_head: {gpu: 1, slurm_partition: gpu}
#   train_reference_head: {gpu: 1, slurm_partition: gpu}
