# Stage 4, tracklets: the feature-tracklet sets of formulations I-V from the train (TR),
# val (VAL) and test (TS) identities, and their summary. They index crops (rows shared with
# the features files), so a retrained embedding does not rebuild them.

TRACKLET_SETS = [f"{kind}{i}" for kind in ("TR", "VAL", "TS") for i in range(1, 6)]


wildcard_constraints:
    tset=r"(TR|VAL|TS)[1-5]",


rule tracklets:
    input:
        crops=CROPS,
        split="results/splits/identities.parquet",
    output:
        "results/tracklets/{tset}.parquet",
    params:
        code=code_version("tracklets"),
        settings=settings_json(config, "tracklets"),
        seed=config["seed"],
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    benchmark:
        "results/benchmarks/tracklets/{tset}.tsv"
    log:
        "results/logs/tracklets/{tset}.log",
    shell:
        "python -m msdoas tracklets --threads {threads} --set {wildcards.tset} --crops {input.crops:q}"
        " --split {input.split:q} --settings {params.settings:q} --seed {params.seed}"
        " --out {output:q} 2> {log:q}"


rule tracklet_summary:
    input:
        expand("results/tracklets/{tset}.parquet", tset=TRACKLET_SETS),
    output:
        "results/tracklets/summary.csv",
    params:
        code=code_version("tracklet-summary"),
        settings=settings_json(config, "tracklet-summary"),
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    benchmark:
        "results/benchmarks/tracklet_summary/summary.tsv"
    log:
        "results/logs/tracklets/summary.log",
    shell:
        "python -m msdoas tracklet-summary --sets {input:q} --settings {params.settings:q}"
        " --out {output:q} 2> {log:q}"
