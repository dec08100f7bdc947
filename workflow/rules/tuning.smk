# Stage 9, tuning (not part of all: `snakemake --cores 2 tune`): every tracker variant's
# settings tried on the validation sequences (people no model learnt from), one grid key
# at a time; every trial with its scores, and the winners as a config snippet.

TUNING_TABLES = expand("results/tuning/{variant}.csv", variant=VARIANTS)


rule tune_tracker:
    """One variant's settings tried on the validation sequences (results/tuning/)."""
    input:
        unpack(tuning_inputs),
    output:
        "results/tuning/{variant}.csv",
    params:
        code=code_version("tune"),
        dirs=[ref.path for ref in VALIDATION_SEQUENCES],
        frames=[ref.frame_range for ref in VALIDATION_SEQUENCES],
        settings=settings_json(config, "tune",
                               sequences=[ref.name for ref in VALIDATION_SEQUENCES]),
        options=tuning_options,
    threads: 1
    resources:
        mem_mb=3000,
        runtime=60,
    benchmark:
        "results/benchmarks/tune_tracker/{variant}.tsv"
    log:
        "results/logs/tuning/{variant}.log",
    shell:
        "python -m msdoas tune --threads {threads} --variant {wildcards.variant}"
        " --sequence-dirs {params.dirs:q} --frame-ranges {params.frames} {params.options}"
        " --settings {params.settings:q}"
        " --out {output:q} 2> {log:q}"


rule tuning_table:
    input:
        TUNING_TABLES,
    output:
        csv=report("results/tuning/tracker.csv", caption="../report/tuning.rst",
                   category="Tracking"),
        md="results/tuning/tracker.md",
        best="results/tuning/best.yaml",
    params:
        code=code_version("tuning-table"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    benchmark:
        "results/benchmarks/tuning_table/table.tsv"
    log:
        "results/logs/tuning/table.log",
    shell:
        "python -m msdoas tuning-table --tables {input:q} --out-csv {output.csv:q}"
        " --out-md {output.md:q} --out-yaml {output.best:q} 2> {log:q}"


rule tune:
    """The tracker settings chosen on the validation sequences: results/tuning/best.yaml
    (copy it into config.yaml's tracker.variant_settings to use them)."""
    input:
        rules.tuning_table.output,


# The transfer check (not part of all: `snakemake --cores 2 transfer`): do settings chosen on
# the validation sequences transfer to real ones? The same single-key changes around each
# variant's configured settings, scored on both (tracker.real_sequences: real sequences with
# gt, tracked whole).

REAL_TRACKED = real_tracked()
TRANSFER_VARIANTS = config.get("tuning", {}).get("transfer_variants", ["msdoas"])


rule transfer_variant:
    """One variant's single-key changes scored on val/ and on the real sequences."""
    input:
        unpack(transfer_inputs),
    output:
        "results/tuning/transfer-{variant}.csv",
    params:
        code=code_version("transfer"),
        dirs=[ref.path for ref in VALIDATION_SEQUENCES],
        frames=[ref.frame_range for ref in VALIDATION_SEQUENCES],
        real=[ref.path for ref in REAL_TRACKED],
        settings=lambda w: settings_json(
            config, "transfer", variant=w.variant,
            sequences=[ref.name for ref in [*VALIDATION_SEQUENCES, *REAL_TRACKED]]),
        options=transfer_options,
    threads: 1
    resources:
        mem_mb=3000,
        runtime=60,
    benchmark:
        "results/benchmarks/transfer_variant/{variant}.tsv"
    log:
        "results/logs/tuning/transfer-{variant}.log",
    shell:
        "python -m msdoas transfer --threads {threads} --variant {wildcards.variant}"
        " --sequence-dirs {params.dirs:q} --frame-ranges {params.frames}"
        " --real-dirs {params.real:q} {params.options} --settings {params.settings:q}"
        " --out {output:q} 2> {log:q}"


rule transfer:
    """results/tuning/transfer.csv: every change's HOTA delta on val/ and on the real
    sequences; transfer.md: their Spearman correlation; transfer.png: the scatter."""
    input:
        expand("results/tuning/transfer-{variant}.csv", variant=TRANSFER_VARIANTS),
    output:
        csv="results/tuning/transfer.csv",
        md="results/tuning/transfer.md",
        png="results/tuning/transfer.png",
    params:
        code=code_version("transfer-table"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    log:
        "results/logs/tuning/transfer-table.log",
    shell:
        "python -m msdoas transfer-table --tables {input:q} --out-csv {output.csv:q}"
        " --out-md {output.md:q} --out-png {output.png:q} 2> {log:q}"
