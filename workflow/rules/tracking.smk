# Stage 7, tracking: the online tracker (variants msdoas, ssdoas, motion) on every tracked
# sequence and detector copy, the MOTChallenge metrics per variant, their comparison, and
# an overlay video of one tracked sequence.

TRACKED = {ref.name: ref for ref in pipeline.tracked_sequences(config)}
VARIANTS = config["tracker"]["variants"]
TRACKER_JSON = json.dumps(config["tracker"], sort_keys=True)
TRACKING_HEAD = f"results/heads/{config['tracker']['head']}.pt"
OVERLAY_SEQUENCE = next((n for n, r in TRACKED.items() if r.detector == "FRCNN"),
                        next(iter(TRACKED), None))
MOT_TABLES = expand("results/tables/mot_{variant}.csv", variant=VARIANTS)
TRACKING_TARGETS = []
if TRACKED:
    TRACKING_TARGETS = ["results/tables/mot_comparison.csv",
                        f"results/figures/tracking_{OVERLAY_SEQUENCE}.mp4"]


wildcard_constraints:
    variant="|".join(VARIANTS),


def tracking_models(wildcards):
    models = {}
    if wildcards.variant != "motion":
        models["embedding"] = "results/embedding/model.pt"
    if wildcards.variant == "msdoas":
        models["head"] = TRACKING_HEAD
    return models


rule track:
    input:
        unpack(tracking_models),
        seqinfo=lambda w: TRACKED[w.seq].seqinfo,
        det=lambda w: TRACKED[w.seq].det,
    output:
        "results/tracking/{variant}/{seq}.txt",
    params:
        sequence_dir=lambda w: TRACKED[w.seq].path,
        settings=TRACKER_JSON,
        memory=config["tracklets"]["T"],
        bf16=str(config["embedding"]["bf16"]).lower(),
        device=config["device"],
        models=lambda w, input: " ".join(f"--{k} {v}" for k, v in input.items()
                                         if k in ("embedding", "head")),
    threads: 1
    resources:
        mem_mb=2000,
    log:
        "results/logs/tracking/{variant}/{seq}.log",
    shell:
        "python -m msdoas track --variant {wildcards.variant} --sequence-dir"
        " {params.sequence_dir} {params.models} --settings {params.settings:q}"
        " --memory {params.memory} --bf16 {params.bf16} --device {params.device}"
        " --out {output} 2> {log}"


rule mot_metrics:
    """Table 4 of the paper for one variant: per sequence and global."""
    input:
        results=lambda w: [f"results/tracking/{w.variant}/{name}.txt" for name in TRACKED],
        gt=[ref.gt for ref in TRACKED.values() if os.path.exists(ref.gt) or SYNTHETIC],
    output:
        csv=report("results/tables/mot_{variant}.csv", caption="../report/mot.rst",
                   category="Tracking"),
        md="results/tables/mot_{variant}.md",
    params:
        dirs=" ".join(ref.path for ref in TRACKED.values()),
    threads: 1
    resources:
        mem_mb=2000,
    log:
        "results/logs/tracking/metrics_{variant}.log",
    shell:
        "python -m msdoas mot-metrics --results {input.results} --sequence-dirs {params.dirs}"
        " --title 'Tracker {wildcards.variant}' --out-csv {output.csv} --out-md {output.md}"
        " 2> {log}"


rule mot_comparison:
    input:
        MOT_TABLES,
    output:
        csv=report("results/tables/mot_comparison.csv", caption="../report/mot.rst",
                   category="Tracking"),
        md="results/tables/mot_comparison.md",
    threads: 1
    resources:
        mem_mb=500,
    log:
        "results/logs/tracking/comparison.log",
    shell:
        "python -m msdoas mot-comparison --tables {input} --out-csv {output.csv}"
        " --out-md {output.md} 2> {log}"


if TRACKED:

    rule tracking_overlay:
        """A video of one tracked sequence with ids and colours, to see identity switches."""
        input:
            results=f"results/tracking/{VARIANTS[0]}/{OVERLAY_SEQUENCE}.txt",
            seqinfo=TRACKED[OVERLAY_SEQUENCE].seqinfo,
        output:
            report(f"results/figures/tracking_{OVERLAY_SEQUENCE}.mp4",
                   caption="../report/overlay.rst", category="Tracking"),
        params:
            sequence_dir=TRACKED[OVERLAY_SEQUENCE].path,
            frames=config["tracker"]["overlay_frames"],
        threads: 1
        resources:
            mem_mb=1000,
        log:
            "results/logs/tracking/overlay.log",
        shell:
            "python -m msdoas overlay --sequence-dir {params.sequence_dir} --results"
            " {input.results} --frames {params.frames} --out {output} 2> {log}"
