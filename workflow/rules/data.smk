# Stage 1, data: the synthetic MOT17-like default (one job per sequence, writing its DPM,
# FRCNN and SDP copies) or a real MOTChallenge root used as it is; preview sheets.

if SYNTHETIC:

    rule synth_sequence:
        output:
            seqinfo=synth_copies("seqinfo.ini"),
            gt=synth_copies("gt", "gt.txt"),
            det=synth_copies("det", "det.txt"),
            images=[directory(p) for p in synth_copies("img1")],
        params:
            code=code_version("synth"),
            job=lambda wildcards: pipeline.synth_job(config, wildcards.base),
            root=lambda wildcards, output: synth_root_of(output.seqinfo[0]),
        threads: 1
        priority: BEFORE_EMBEDDING_PRIORITY
        resources:
            mem_mb=1500,
            runtime=30,
        benchmark:
            "results/benchmarks/synth_sequence/{split}-{base}.tsv"
        log:
            "results/logs/synth/{split}-{base}.log",
        shell:
            "python -m msdoas synth --threads {threads} --root {params.root:q} --job {params.job:q} 2> {log:q}"


rule dataset:
    """Every sequence folder of the configured dataset (generated, or checked to exist);
    the tracker's validation sequences only where the tune target asks for them."""
    input:
        [ref.seqinfo for ref in DATASET_SEQUENCES],
        [ref.gt for ref in DATASET_SEQUENCES if SYNTHETIC or os.path.exists(ref.gt)],
        [ref.det for ref in DATASET_SEQUENCES if SYNTHETIC or os.path.exists(ref.det)],


rule preview:
    """A sheet of frames with gt boxes and identities (or, without gt, the detections and
    their scores), for a person to look at the data."""
    input:
        unpack(preview_inputs),
    output:
        "results/preview/{seq}.jpg",
    params:
        code=code_version("preview"),
        sequence_dir=lambda w: SEQUENCE_BY_NAME[w.seq].path,
        settings=settings_json(config, "preview"),
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    benchmark:
        "results/benchmarks/preview/{seq}.tsv"
    log:
        "results/logs/preview/{seq}.log",
    shell:
        "python -m msdoas preview --sequence-dir {params.sequence_dir:q} --out {output:q}"
        " --settings {params.settings:q} 2> {log:q}"
