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
        frames=lambda w: UNIQUE_BY_BASE[w.seq].frame_range,  # the learning half, or all
        settings=settings_json(config, "crops"),
    threads: 1
    priority: BEFORE_EMBEDDING_PRIORITY
    resources:
        mem_mb=2000,
        runtime=30,
    benchmark:
        "results/benchmarks/crops/{seq}.tsv"
    log:
        "results/logs/crops/{seq}.log",
    shell:
        "python -m msdoas crops --threads {threads} --sequence-dir {params.sequence_dir:q} --out {output:q}"
        " --frame-range {params.frames} --settings {params.settings:q} 2> {log:q}"


rule identity_split:
    """train / val / test identities, disjoint, across all sequences."""
    input:
        CROPS,
    output:
        "results/splits/identities.parquet",
    params:
        code=code_version("split"),
        folders=[ref.split or "train" for ref in LEARNING_SEQUENCES],
        settings=settings_json(config, "split"),
    threads: 1
    priority: BEFORE_EMBEDDING_PRIORITY
    resources:
        mem_mb=1000,
        runtime=10,
    benchmark:
        "results/benchmarks/identity_split/identities.tsv"
    log:
        "results/logs/split/identities.log",
    shell:
        "python -m msdoas split --crops {input:q} --folders {params.folders:q}"
        " --settings {params.settings:q} --out {output:q} 2> {log:q}"
