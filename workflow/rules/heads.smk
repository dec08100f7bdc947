# Stage 5, heads: one MS-DoAS head per training set TR1..TR5 (model selection on VALi), and
# the literal separable "concat" head as an ablation.



REFERENCE_HEADS = ("concat", "distances")  # the literal head, the distance-set baseline


wildcard_constraints:
    i=r"[1-5]",
    reference="|".join(REFERENCE_HEADS),


rule train_head:
    input:
        train="results/tracklets/TR{i}.parquet",
        val="results/tracklets/VAL{i}.parquet",
        features=FEATURES,
    output:
        model="results/heads/TR{i}.pt",
        history="results/heads/TR{i}.csv",
    params:
        code=code_version("train-head"),
        settings=lambda w: settings_json(config, "train-head", train_set=f"TR{w.i}"),
        seed=lambda w: config["seed"] + int(w.i),
    threads: 1
    resources:
        mem_mb=3000,
        runtime=180,
        gpu=0,  # CUDA helps here: set 1 on GPU nodes (profiles/slurm, --set-resources)
    benchmark:
        "results/benchmarks/train_head/TR{i}.tsv"
    log:
        "results/logs/heads/TR{i}.log",
    shell:
        "python -m msdoas train-head --threads {threads} --train {input.train} --val {input.val}"
        " --features {input.features} --settings {params.settings:q} --seed {params.seed}"
        " --out-model {output.model} --out-history {output.history} 2> {log}"


rule train_reference_head:
    """The reference rows of the tables: the paper's literal concatenate + FC head
    (``concat``, additively separable: the ablation) and the distance-set baseline
    (``distances``: an MLP on the sorted single-shot distances, no LSTM)."""
    input:
        train="results/tracklets/TR{i}.parquet",
        val="results/tracklets/VAL{i}.parquet",
        features=FEATURES,
    output:
        model="results/heads/{reference}-TR{i}.pt",
        history="results/heads/{reference}-TR{i}.csv",
    params:
        code=code_version("train-head"),
        settings=lambda w: settings_json(config, "train-head", train_set=f"TR{w.i}",
                                         contrast=w.reference),
        seed=lambda w: config["seed"] + int(w.i),
    threads: 1
    resources:
        mem_mb=3000,
        runtime=180,
        gpu=0,  # CUDA helps here: set 1 on GPU nodes (profiles/slurm, --set-resources)
    benchmark:
        "results/benchmarks/train_reference_head/{reference}-TR{i}.tsv"
    log:
        "results/logs/heads/{reference}-TR{i}.log",
    shell:
        "python -m msdoas train-head --threads {threads} --train {input.train} --val {input.val}"
        " --features {input.features} --settings {params.settings:q} --seed {params.seed}"
        " --out-model {output.model} --out-history {output.history} 2> {log}"
