# Stage 5, heads: one MS-DoAS head per training set TR1..TR5 (model selection on VALi), and
# the reference heads of the tables (msdoas.settings.REFERENCE_HEADS).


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
        seed=lambda w: head_seed(config, f"TR{w.i}"),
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
        "python -m msdoas train-head --threads {threads} --train {input.train:q} --val {input.val:q}"
        " --features {input.features:q} --settings {params.settings:q} --seed {params.seed}"
        " --out-model {output.model:q} --out-history {output.history:q} 2> {log:q}"


rule train_reference_head:
    """The reference rows of the tables: the paper's literal concatenate + FC head
    (``concat``, additively separable: the ablation), the distance-set baseline
    (``distances``: an MLP on the sorted single-shot distances, no LSTM), the default with
    the LSTM and interaction branches (``lstm``) and the paper's architecture trained as the
    paper trains it (``paper``)."""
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
                                         reference=w.reference),
        seed=lambda w: head_seed(config, f"TR{w.i}"),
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
        "python -m msdoas train-head --threads {threads} --train {input.train:q} --val {input.val:q}"
        " --features {input.features:q} --settings {params.settings:q} --seed {params.seed}"
        " --out-model {output.model:q} --out-history {output.history:q} 2> {log:q}"


rule head_weights:
    """A head's weights as NumPy arrays (the tracker's layout): a track job of a head without
    an LSTM then runs without importing torch."""
    input:
        "results/heads/TR{i}.pt",
    output:
        "results/heads/TR{i}.npz",
    params:
        code=code_version("head-weights"),
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    benchmark:
        "results/benchmarks/head_weights/TR{i}.tsv"
    log:
        "results/logs/heads/TR{i}_weights.log",
    shell:
        "python -m msdoas head-weights --model {input:q} --out {output:q} 2> {log:q}"


# The seed spread (not part of all): `snakemake --cores 2 seed_spread` trains TR4 and TR5
# once per evaluation.spread_seeds, each a head.seed run, and scores each on TS4 and TS5.
SPREAD_SEEDS = config["evaluation"]["spread_seeds"]
SPREAD_TEST_SETS = (4, 5)
SPREAD_ROCS = expand("results/seeds/roc/TR{i}-seed{s}_TS{j}.csv", i=(4, 5), s=SPREAD_SEEDS,
                     j=SPREAD_TEST_SETS)


rule train_head_seed:
    """One head trained as head.seed run {s} (the seed is its only difference)."""
    input:
        train="results/tracklets/TR{i}.parquet",
        val="results/tracklets/VAL{i}.parquet",
        features=FEATURES,
    output:
        model="results/seeds/TR{i}-seed{s}.pt",
        history="results/seeds/TR{i}-seed{s}.csv",
    wildcard_constraints:
        s=r"\d+",
    params:
        code=code_version("train-head"),
        settings=lambda w: settings_json(config, "train-head", train_set=f"TR{w.i}"),
        seed=lambda w: head_seed(config, f"TR{w.i}", run=int(w.s)),
    threads: 1
    resources:
        mem_mb=3000,
        runtime=180,
    benchmark:
        "results/benchmarks/train_head_seed/TR{i}-seed{s}.tsv"
    log:
        "results/logs/seeds/TR{i}-seed{s}.log",
    shell:
        "python -m msdoas train-head --threads {threads} --train {input.train:q} --val {input.val:q}"
        " --features {input.features:q} --settings {params.settings:q} --seed {params.seed}"
        " --out-model {output.model:q} --out-history {output.history:q} 2> {log:q}"


rule evaluate_head_seed:
    """One spread head on TS4 and TS5 (one job: the features are loaded once)."""
    input:
        model="results/seeds/TR{i}-seed{s}.pt",
        tracklets=test_set_paths(SPREAD_TEST_SETS),
        features=FEATURES,
    output:
        expand("results/seeds/roc/TR{{i}}-seed{{s}}_TS{j}.csv", j=SPREAD_TEST_SETS),
    wildcard_constraints:
        s=r"\d+",
    params:
        code=code_version("evaluate"),
    threads: 1
    resources:
        mem_mb=2500,
        runtime=30,
    benchmark:
        "results/benchmarks/evaluate_head_seed/TR{i}-seed{s}.tsv"
    log:
        "results/logs/seeds/roc_TR{i}-seed{s}.log",
    shell:
        evaluate_shell("{input.model:q}")


rule seed_spread:
    """Mean and standard deviation over the spread seeds of TR4's and TR5's max accuracy
    on TS4 and TS5."""
    input:
        SPREAD_ROCS,
    output:
        csv="results/tables/seed_spread.csv",
        md="results/tables/seed_spread.md",
    params:
        code=code_version("seed-spread"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    benchmark:
        "results/benchmarks/seed_spread/seed_spread.tsv"
    log:
        "results/logs/seeds/spread.log",
    shell:
        "python -m msdoas seed-spread --rocs {input:q} --out-csv {output.csv:q} --out-md {output.md:q}"
        " 2> {log:q}"
