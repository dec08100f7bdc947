# Stage 7b, tuning (not part of all: `snakemake --cores 2 tune`): every tracker variant's
# settings tried on the validation sequences (people no model learnt from), one grid key
# at a time; every trial with its scores, and the winners as a config snippet.

TUNING_TABLES = expand("results/tuning/{variant}.csv", variant=VARIANTS)


def tuning_inputs(wildcards):
    if not VALIDATION_SEQUENCES:
        raise ValueError("tune: no validation sequences: the synthetic default has them in "
                         "val/ (synth.val_sequences), the half protocol in the train "
                         "sequences' learning halves; this dataset has neither")
    inputs = {"seqinfo": [ref.seqinfo for ref in VALIDATION_SEQUENCES],
              "gt": [ref.gt for ref in VALIDATION_SEQUENCES]}
    if wildcards.variant != "motion":
        inputs["detections"] = sorted({f"results/detections/{ref.base}"
                                       for ref in VALIDATION_SEQUENCES})
    if wildcards.variant == "msdoas":
        inputs["head"] = TRACKING_HEAD
    return inputs


def tuning_options(wildcards, input):
    options = []
    if "detections" in input.keys():
        files = [f"results/detections/{ref.base}/{ref.name}.parquet"
                 for ref in VALIDATION_SEQUENCES]
        options.append("--detections " + " ".join(shlex.quote(f) for f in files))
    if "head" in input.keys():
        options.append(f"--head {shlex.quote(str(input.head))}")
    return " ".join(options)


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
