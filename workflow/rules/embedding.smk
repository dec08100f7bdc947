# Stage 3, embedding: Siamese training of the VGG11-based net on train identities (model
# selection on val pairs), then the features of every crop.


rule train_embedding:
    input:
        crops=CROPS,
        split="results/splits/identities.parquet",
    output:
        model="results/embedding/model.pt",
        history="results/embedding/training.csv",
    params:
        code=code_version("train-embedding"),
        settings=settings_json(config, "train-embedding"),
        seed=config["seed"],
        device=config["device"],
    threads: 2
    priority: BEFORE_EMBEDDING_PRIORITY
    resources:
        mem_mb=6000,
        runtime=360,
        gpu=0,  # CUDA helps here: set 1 on GPU nodes (profiles/slurm, --set-resources)
    benchmark:
        "results/benchmarks/train_embedding/train.tsv"
    log:
        "results/logs/embedding/train.log",
    shell:
        "python -m msdoas train-embedding --threads {threads} --crops {input.crops:q} --split {input.split:q}"
        " --settings {params.settings:q} --seed {params.seed} --device {params.device}"
        " --out-model {output.model:q} --out-history {output.history:q} 2> {log:q}"


rule embed_features:
    input:
        model="results/embedding/model.pt",
        crops="results/crops/{seq}.parquet",
        split="results/splits/identities.parquet",
    output:
        "results/features/{seq}.parquet",
    params:
        code=code_version("embed"),
        settings=settings_json(config, "embed"),
        device=config["device"],
    threads: 1
    resources:
        mem_mb=3000,
        runtime=60,
        gpu=0,  # CUDA helps here: set 1 on GPU nodes (profiles/slurm, --set-resources)
    benchmark:
        "results/benchmarks/embed_features/{seq}.tsv"
    log:
        "results/logs/features/{seq}.log",
    shell:
        "python -m msdoas embed --threads {threads} --model {input.model:q} --crops {input.crops:q}"
        " --split {input.split:q} --settings {params.settings:q} --device {params.device}"
        " --out {output:q} 2> {log:q}"
