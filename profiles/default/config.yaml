# The workflow's default profile: Snakemake reads it by itself (profiles/default beside the
# Snakefile) for every run, also beside --profile profiles/slurm.
# A failed job's log is printed on the console, so its `file:line: problem. Fix: ...` line
# is seen where the run was started, not only in results/logs/.
show-failed-logs: true
