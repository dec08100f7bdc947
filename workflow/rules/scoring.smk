# Stage 8, scoring: the MOTChallenge metrics of every reported variant (the paper's Table 4),
# their comparison, the TrackEval layout of gt and results, and the submission zips. The
# tracked sequences and variants come from tracking.smk.

MOT_TABLES = expand("results/tables/mot_{variant}.csv", variant=REPORTED_VARIANTS)
# A MOTChallenge submission of every tracked test-folder sequence without gt (each detector
# copy), per variant: results/submission/<variant>.zip.
SUBMITTED = [name for name, ref in TRACKED.items() if ref.split == "test" and not ref.has_gt]
SUBMISSIONS = (expand("results/submission/{variant}.zip",
                      variant=[v for v in REPORTED_VARIANTS if v not in SWAPS])
               if SUBMITTED else [])
# what `all` asks of tracking and scoring
TRACKING_TARGETS = []
if TRACKED:
    TRACKING_TARGETS = ["results/tables/mot_comparison.csv", "results/trackeval",
                        f"results/figures/tracking_{OVERLAY_SEQUENCE}.mp4", *SUBMISSIONS]


rule mot_metrics:
    """Table 4 of the paper for one variant (online or offline): per sequence and global."""
    wildcard_constraints:
        variant=REPORTED_PATTERN,
    input:
        results=lambda w: [f"results/tracking/{w.variant}/{name}.txt" for name in TRACKED],
        gt=[ref.gt for ref in TRACKED.values() if os.path.exists(ref.gt) or SYNTHETIC],
    output:
        csv=report("results/tables/mot_{variant}.csv", caption="../report/mot.rst",
                   category="Tracking"),
        md="results/tables/mot_{variant}.md",
    params:
        code=code_version("mot-metrics"),
        dirs=[ref.path for ref in TRACKED.values()],
        frames=[ref.frame_range for ref in TRACKED.values()],
    threads: 1
    resources:
        mem_mb=2000,
        runtime=60,
    benchmark:
        "results/benchmarks/mot_metrics/{variant}.tsv"
    log:
        "results/logs/tracking/metrics_{variant}.log",
    shell:
        "python -m msdoas mot-metrics --threads {threads} --results {input.results:q} --sequence-dirs {params.dirs:q}"
        " --frame-ranges {params.frames}"
        " --title 'Tracker {wildcards.variant}' --out-csv {output.csv:q} --out-md {output.md:q}"
        " 2> {log:q}"


rule trackeval_export:
    """The tracked sequences' gt and every variant's results in TrackEval's layout, to
    rerun TrackEval's own script on them (docs/method.md)."""
    input:
        results=[f"results/tracking/{v}/{name}.txt" for v in REPORTED_VARIANTS
                 for name in TRACKED],
        gt=[ref.gt for ref in TRACKED.values() if os.path.exists(ref.gt) or SYNTHETIC],
    output:
        directory("results/trackeval"),
    params:
        code=code_version("trackeval-export"),
        variants=REPORTED_VARIANTS,
        dirs=[ref.path for ref in TRACKED.values()],
        frames=[ref.frame_range for ref in TRACKED.values()],
        benchmark=pipeline.benchmark_name(config),
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    benchmark:
        "results/benchmarks/trackeval_export/export.tsv"
    log:
        "results/logs/tracking/trackeval_export.log",
    shell:
        "python -m msdoas trackeval-export --results {input.results:q} --variants"
        " {params.variants} --sequence-dirs {params.dirs:q} --frame-ranges {params.frames}"
        " --benchmark {params.benchmark:q}"
        " --out {output:q} 2> {log:q}"


rule submission:
    wildcard_constraints:
        variant=REPORTED_PATTERN,
    input:
        lambda w: [f"results/tracking/{w.variant}/{name}.txt" for name in SUBMITTED],
    output:
        "results/submission/{variant}.zip",
    params:
        code=code_version("submission"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    benchmark:
        "results/benchmarks/submission/{variant}.tsv"
    log:
        "results/logs/tracking/submission_{variant}.log",
    shell:
        "python -m msdoas submission --results {input:q} --out {output:q} 2> {log:q}"


rule mot_comparison:
    input:
        MOT_TABLES,
    output:
        csv=report("results/tables/mot_comparison.csv", caption="../report/mot.rst",
                   category="Tracking"),
        md="results/tables/mot_comparison.md",
    params:
        code=code_version("mot-comparison"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    benchmark:
        "results/benchmarks/mot_comparison/comparison.tsv"
    log:
        "results/logs/tracking/comparison.log",
    shell:
        "python -m msdoas mot-comparison --tables {input:q} --out-csv {output.csv:q}"
        " --out-md {output.md:q} 2> {log:q}"
