# Stage 2, crops: 64x128 gt crops of each unique sequence (one detector copy), and the one
# identity split that every later step reuses.


rule crops:
    """Crops of one sequence, from the gt rows kept by crops.classes / crops.min_visibility."""
    input:
        seqinfo=lambda w: UNIQUE_BY_BASE[w.seq].seqinfo,
        gt=lambda w: UNIQUE_BY_BASE[w.seq].gt,
    output:
        "results/crops/{seq}.parquet",
    params:
        code=code_version("crops"),
        sequence_dir=lambda w: UNIQUE_BY_BASE[w.seq].path,
        classes=" ".join(map(str, config["crops"]["classes"])),
        min_visibility=config["crops"]["min_visibility"],
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    benchmark:
        "results/benchmarks/crops/{seq}.tsv"
    log:
        "results/logs/crops/{seq}.log",
    shell:
        "python -m msdoas crops --threads {threads} --sequence-dir {params.sequence_dir} --out {output}"
        " --classes {params.classes} --min-visibility {params.min_visibility} 2> {log}"


rule identity_split:
    """train / val / test identities, disjoint, across all sequences."""
    input:
        CROPS,
    output:
        "results/splits/identities.parquet",
    params:
        code=code_version("split"),
        folders=" ".join(ref.split or "train" for ref in UNIQUE_SEQUENCES),
        val_fraction=config["split"]["val_fraction"],
        test_fraction=config["split"]["test_fraction"],
        seed=config["seed"],
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    benchmark:
        "results/benchmarks/split/identities.tsv"
    log:
        "results/logs/split/identities.log",
    shell:
        "python -m msdoas split --crops {input} --folders {params.folders}"
        " --val-fraction {params.val_fraction} --test-fraction {params.test_fraction}"
        " --seed {params.seed} --out {output} 2> {log}"
