# Stage 7, tracking: the detections' features (one job per sequence for all its detector
# copies), the online tracker (every variant of tracker.variants) on every tracked sequence
# and detector copy, the offline variants (interpolation.variants: their gaps filled) and an
# overlay video of one tracked sequence. Their scores: scoring.smk.

import re

from msdoas.mot.sequences import preferred_detector
from msdoas.tracking.interpolation import INTERPOLATED_SUFFIX
from msdoas.tracking.variants import settings_swaps

TRACKED = {ref.name: ref for ref in pipeline.tracked_sequences(config)}
TRACKED_BY_BASE = pipeline.group_by_base(TRACKED.values())
# Sequences whose detections are embedded: the tracked ones and the tune target's.
# (By name: the half protocol tracks and tunes on parts of the same folders.)
EMBEDDED_BY_BASE = pipeline.group_by_base(
    {ref.name: ref for ref in [*VALIDATION_SEQUENCES, *TRACKED.values()]}.values())
VARIANTS = config["tracker"]["variants"]  # online: the tracker's own output
# offline: an online variant's output with its short gaps filled (rule interpolate), for
# the variants of interpolation.variants that are tracked
INTERPOLATED = [f"{v}{INTERPOLATED_SUFFIX}"
                for v in config.get("interpolation", {}).get("variants", []) if v in VARIANTS]
SWAPS = settings_swaps(VARIANTS)  # ssdoas@msdoas: ssdoas with msdoas's settings
REPORTED_VARIANTS = VARIANTS + SWAPS + INTERPOLATED  # scored, exported and submitted
REPORTED_PATTERN = "|".join(re.escape(v) for v in REPORTED_VARIANTS)  # their {variant}
TRACKING_HEAD = f"results/heads/{config['tracker']['head']}.npz"  # rule head_weights
OVERLAY_DETECTOR = preferred_detector(r.detector for r in TRACKED.values()) if TRACKED else None
OVERLAY_SEQUENCE = next((n for n, r in TRACKED.items() if r.detector == OVERLAY_DETECTOR), None)


wildcard_constraints:
    variant="|".join(re.escape(v) for v in VARIANTS + SWAPS),  # online; the rules that take
    # offline ones too say so
    tracked_base="|".join(re.escape(b) for b in EMBEDDED_BY_BASE) or "^$",


rule embed_detections:
    """Features of every detection of one sequence's detector copies (frames decoded once)."""
    input:
        model="results/embedding/model.pt",
        seqinfo=lambda w: [ref.seqinfo for ref in EMBEDDED_BY_BASE[w.tracked_base]],
        det=lambda w: [ref.det for ref in EMBEDDED_BY_BASE[w.tracked_base]],
    output:
        directory("results/detections/{tracked_base}"),
    params:
        code=code_version("embed-detections"),
        dirs=lambda w: [ref.path for ref in EMBEDDED_BY_BASE[w.tracked_base]],
        out=lambda w, output: [f"{output[0]}/{ref.name}.parquet"
                               for ref in EMBEDDED_BY_BASE[w.tracked_base]],
        settings=settings_json(config, "embed-detections"),
        device=config["device"],
    threads: 1
    resources:
        mem_mb=3000,
        runtime=60,
        gpu=0,  # CUDA helps here: set 1 on GPU nodes (profiles/slurm, --set-resources)
    benchmark:
        "results/benchmarks/embed_detections/{tracked_base}.tsv"
    log:
        "results/logs/detections/{tracked_base}.log",
    shell:
        "python -m msdoas embed-detections --threads {threads} --model {input.model:q} --sequence-dirs {params.dirs:q}"
        " --settings {params.settings:q} --device {params.device} --out {params.out:q}"
        " 2> {log:q}"


rule track:
    input:
        unpack(tracking_inputs),
        seqinfo=lambda w: TRACKED[w.seq].seqinfo,
        det=lambda w: TRACKED[w.seq].det,
    output:
        "results/tracking/{variant}/{seq}.txt",
    params:
        code=code_version("track"),
        sequence_dir=lambda w: TRACKED[w.seq].path,
        frames=lambda w: TRACKED[w.seq].frame_range,  # the tracked half, or all
        settings=lambda w: settings_json(config, "track", sequence=TRACKED[w.seq].name,
                                         variant=w.variant),
        options=tracking_options,
    threads: 1
    resources:
        mem_mb=2000,
        runtime=60,
        gpu=0,  # CUDA helps here: set 1 on GPU nodes (profiles/slurm, --set-resources)
    benchmark:
        "results/benchmarks/track/{variant}/{seq}.tsv"
    log:
        "results/logs/tracking/{variant}/{seq}.log",
    shell:
        "python -m msdoas track --threads {threads} --variant {wildcards.variant} --sequence-dir"
        " {params.sequence_dir:q} --frame-range {params.frames} {params.options}"
        " --settings {params.settings:q}"
        " --out {output:q} 2> {log:q}"


rule interpolate:
    """An online variant's track file with its gaps of up to interpolation.max_gap frames
    filled (the offline variant <variant>-interpolated; docs/method.md)."""
    input:
        "results/tracking/{variant}/{seq}.txt",
    output:
        f"results/tracking/{{variant}}{INTERPOLATED_SUFFIX}/{{seq}}.txt",
    params:
        code=code_version("interpolate"),
        settings=settings_json(config, "interpolate"),
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    benchmark:
        f"results/benchmarks/interpolate/{{variant}}{INTERPOLATED_SUFFIX}/{{seq}}.tsv"
    log:
        f"results/logs/tracking/{{variant}}{INTERPOLATED_SUFFIX}/{{seq}}.log",
    shell:
        "python -m msdoas interpolate --results {input:q} --settings {params.settings:q}"
        " --out {output:q} 2> {log:q}"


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
            code=code_version("overlay"),
            sequence_dir=lambda w, input: os.path.dirname(input.seqinfo),
            first=(TRACKED[OVERLAY_SEQUENCE].frames or (1,))[0],  # where its tracking starts
            settings=settings_json(config, "overlay"),
        threads: 1
        resources:
            mem_mb=1000,
            runtime=15,
        benchmark:
            "results/benchmarks/tracking_overlay/overlay.tsv"
        log:
            "results/logs/tracking/overlay.log",
        shell:
            "python -m msdoas overlay --sequence-dir {params.sequence_dir:q} --results"
            " {input.results:q} --first-frame {params.first} --settings {params.settings:q}"
            " --out {output:q} 2> {log:q}"
