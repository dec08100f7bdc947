# Stage 8, benchmarks: every rule that does real work writes a Snakemake benchmark record
# under results/benchmarks/; this gathers them into one table (wall s, CPU s, max RSS per
# rule, and the total). It needs every other artifact, so it runs last.

PIPELINE_TARGETS = [
    rules.dataset.input,
    PREVIEWS,
    "results/embedding/training.csv",
    FEATURES,
    "results/tracklets/summary.csv",
    rules.tables.output,
    ROC_FIGURES,
    TRACKING_TARGETS,
]


rule benchmark_table:
    input:
        PIPELINE_TARGETS,
    output:
        csv=report("results/tables/benchmarks.csv", caption="../report/benchmarks.rst",
                   category="Performance"),
        md="results/tables/benchmarks.md",
    params:
        code=code_version("benchmark-table"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    log:
        "results/logs/benchmarks.log",
    shell:
        "python -m msdoas benchmark-table --dir results/benchmarks --out-csv {output.csv:q}"
        " --out-md {output.md:q} 2> {log:q}"
