"""The Snakemake workflow: its DAG on the default, a real root, and a small real run."""

from __future__ import annotations

import re
import shutil
import tempfile
from pathlib import Path

import pandas as pd
import pytest
import yaml

from conftest import PROJECT, REAL_DATA, SMALL_CONFIG, run_snakemake

from msdoas.settings import reference_heads
from msdoas.tracking.variants import settings_swaps


snakemake = run_snakemake


def job_counts(output: str) -> dict[str, int]:
    """Parse the 'Job stats' table of a dry run."""
    counts = {}
    table = output.split("Job stats:", 1)[1] if "Job stats:" in output else ""
    for line in table.splitlines():
        match = re.match(r"^(\w+)\s+(\d+)$", line.strip())
        if match and match[1] != "total":
            counts[match[1]] = int(match[2])
    return counts


@pytest.fixture(scope="module")
def default_plan(tmp_path_factory) -> tuple[dict[str, int], dict]:
    """The job counts of ``snakemake -n all`` on the default config, and that config."""
    from msdoas.config import load_config
    out = snakemake(tmp_path_factory.mktemp("plan"), "-n", "all")
    return job_counts(out.stdout), load_config()


def test_the_data_stages_plan_one_job_per_sequence(default_plan):
    counts, config = default_plan
    sequences = config["synth"]["train_sequences"] + config["synth"]["test_sequences"]
    assert counts["synth_sequence"] == sequences  # val/ only for tune
    assert counts["crops"] == counts["embed_features"] == sequences  # one detector copy each
    assert counts["preview"] == config["preview"]["sequences"]
    assert counts["identity_split"] == counts["train_embedding"] == 1


def test_the_tracklet_and_head_stages_plan_one_job_per_set_and_model(default_plan):
    counts, config = default_plan
    assert counts["tracklets"] == 15 and counts["tracklet_summary"] == 1  # TR, VAL, TS x 5
    references = reference_heads(config)
    evaluation = config["evaluation"]  # distances, concat where set, lstm / paper per set
    assert len(references) == 1 + (evaluation["ablation_train_set"] is not None) + len(
        evaluation["lstm_train_sets"]) + len(evaluation["paper_train_sets"])
    assert counts["train_head"] == 5 and counts["train_reference_head"] == len(references)
    # one evaluation job per model (5 heads and the reference heads) on all five test sets
    assert counts["evaluate_head"] == 5 + len(references)
    assert counts["evaluate_single_shot"] == 1
    assert counts["tables"] == counts["roc_figures"] == 1
    assert counts["head_weights"] == 1  # the tracking head's, for torch-free track jobs


def test_the_tracking_stages_plan_one_job_per_tracked_copy_and_variant(default_plan):
    counts, config = default_plan
    copies = config["synth"]["test_sequences"] * len(config["synth"]["detectors"])
    variants = config["tracker"]["variants"]
    offline = [v for v in config["interpolation"]["variants"] if v in variants]
    assert counts["embed_detections"] == config["synth"]["test_sequences"]  # copies at once
    # and ssdoas@msdoas: ssdoas with msdoas's settings
    assert counts["track"] == copies * (len(variants) + len(settings_swaps(variants)))
    assert counts["interpolate"] == copies * len(offline)
    assert counts["tracking_overlay"] == 1


def test_the_scoring_stages_plan_one_job_per_reported_variant(default_plan):
    counts, config = default_plan
    variants = config["tracker"]["variants"]
    reported = len(variants) + len(settings_swaps(variants)) + len(
        config["interpolation"]["variants"])
    assert counts["mot_metrics"] == reported
    assert counts["mot_comparison"] == counts["trackeval_export"] == 1
    assert "submission" not in counts  # every synthetic test sequence has gt
    assert counts["benchmark_table"] == counts["all"] == 1


def test_tune_tracks_only_the_validation_sequences(tmp_path):
    counts = job_counts(snakemake(tmp_path, "-n", "tune").stdout)
    assert counts["synth_sequence"] == 20  # the 14 the heads learn from, and val/'s 6
    assert counts["embed_detections"] == 6  # SYN-15..20 only: nothing of test/
    assert counts["tune_tracker"] == 3 and counts["tuning_table"] == 1
    assert "track" not in counts and "mot_metrics" not in counts


def test_one_roc_target_builds_only_its_chain(tmp_path):
    """TR4's head and its evaluation job, which scores the five test sets at once."""
    out = snakemake(tmp_path, "-n", "results/roc/TR4_TS5.csv")
    assert job_counts(out.stdout) == {"synth_sequence": 14, "crops": 14, "identity_split": 1,
                                      "train_embedding": 1, "embed_features": 14,
                                      "tracklets": 7, "train_head": 1, "evaluate_head": 1}
    assert "results/tracklets/TR4.parquet" in out.stdout
    assert "results/tracklets/TS5.parquet" in out.stdout
    assert "results/roc/TR4_TS1.csv" in out.stdout
    assert "results/tracklets/TR3.parquet" not in out.stdout


def test_the_seed_spread_trains_each_run_and_scores_it_in_one_job(tmp_path):
    """seed_spread: TR4 and TR5 once per run of evaluation.spread_seeds, each from
    seed + i + 1000 s (head_seed), each scored on TS4 and TS5 by one job."""
    from msdoas.config import load_config
    from msdoas.settings import head_seed
    out = snakemake(tmp_path, "-n", "-p", "seed_spread")
    config = load_config()
    runs = config["evaluation"]["spread_seeds"]
    counts = job_counts(out.stdout)
    assert counts["train_head_seed"] == counts["evaluate_head_seed"] == 2 * len(runs)
    assert counts["seed_spread"] == 1 and "train_head" not in counts
    seeds = sorted(int(m) for m in re.findall(r"train-head .*? --seed (\d+)", out.stdout))
    assert seeds == sorted(head_seed(config, f"TR{i}", run=r) for i in (4, 5) for r in runs)
    assert "results/seeds/roc/TR4-seed1_TS4.csv" in out.stdout


def test_a_real_root_runs_with_no_generation(tmp_path, real_root):
    config = tmp_path / "real.yaml"
    config.write_text(yaml.safe_dump({"dataset": {"root": str(real_root), "splits": ["train"]},
                                      "preview": {"sequences": 3, "frames": 2},
                                      "tracker": {"splits": [""]}}))
    out = snakemake(tmp_path, "-n", "all", "--configfile", str(config))
    assert "synth_sequence" not in out.stdout
    counts = job_counts(out.stdout)
    assert counts["crops"] == 3 and counts["embed_features"] == 3 and counts["preview"] == 3
    assert counts["track"] == 12  # the three real sequences, four variants
    previews = [f"results/preview/{n}.jpg" for n in ("MOT17-02-FRCNN-mini", "TUD-Campus")]
    snakemake(tmp_path, *previews, "--configfile", str(config))
    for preview in previews:
        assert (tmp_path / preview).stat().st_size > 10_000


def test_invalid_config_fails_before_any_job(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("synth:\n  noise_sigm: 3\n")
    out = snakemake(tmp_path, "-n", "all", "--configfile", str(config), check=False)
    assert out.returncode != 0
    assert "config key 'synth.noise_sigm' is unknown" in out.stdout + out.stderr


#: the jobs the small config reruns after tracking, after the heads, and of the tracklet sets
TRACKING_JOBS = {"mot_comparison": 1, "trackeval_export": 1, "tracking_overlay": 1,
                 "benchmark_table": 1, "all": 1}
HEAD_JOBS = {"train_head": 5, "train_reference_head": 4, "evaluate_head": 9, "tables": 1,
             "roc_figures": 1, "head_weights": 1}  # the tracking head's NumPy weights
TRACKLET_JOBS = {"tracklets": 15, "tracklet_summary": 1}
#: the msdoas variant's track jobs and what reads them: its offline variant (config.yaml's
#: interpolation.variants) and both metric tables
MSDOAS_JOBS = {"track": 3, "interpolate": 3, "mot_metrics": 2}
#: what the tracklet sets, or anything upstream of the heads, reruns from the heads on
FROM_HEADS_JOBS = {**HEAD_JOBS, **MSDOAS_JOBS, **TRACKING_JOBS}


def test_the_small_run_writes_every_artifact_and_then_has_nothing_to_do(small_run):
    tmp_path = small_run
    root = tmp_path / "results" / "data" / "SYN17"
    assert sorted(p.name for p in (root / "train").iterdir()) == [
        f"SYN-0{i}-{d}" for i in (1, 2) for d in ("DPM", "FRCNN", "SDP")]
    assert (tmp_path / "results" / "preview" / "SYN-01-FRCNN.jpg").is_file()
    assert (tmp_path / "results" / "logs" / "synth" / "train-SYN-01.log").read_text()
    features = pd.read_parquet(tmp_path / "results" / "features" / "SYN-01.parquet")
    assert len(features["feature"].iloc[0]) == 1000
    assert set(features["split"]) <= {"train", "val"}
    assert (tmp_path / "results" / "embedding" / "model.pt").stat().st_size > 0
    accuracy = pd.read_csv(tmp_path / "results" / "tables" / "accuracy.csv")
    assert accuracy["model"].tolist()[:5] == [f"TR{i}" for i in range(1, 6)]
    assert len(accuracy) == 10 and accuracy[[f"TS{j}" for j in range(1, 6)]].notna().all().all()
    assert accuracy["model"].tolist()[7] == "distance-set MLP (TR4)"
    assert accuracy["TS5_val"].notna().sum() == 9  # every trained head; not the single-shot
    roc = pd.read_csv(tmp_path / "results" / "roc" / "TR4_TS5.csv")
    assert list(roc.columns) == ["threshold", "tp", "fp", "tn", "fn", "tpr", "fpr", "ppv",
                                 "f1", "accuracy", "grid", "auc"]
    comparison = pd.read_csv(tmp_path / "results" / "tables" / "mot_comparison.csv")
    # config.yaml's offline variant (the small config adds to it: Snakemake merges them)
    assert comparison["tracker"].tolist() == ["msdoas", "ssdoas", "motion", "ssdoas@msdoas",
                                              "msdoas-interpolated"]
    for name in ("roc_TR1.png", "roc_TS5.png", "tracking_SYN-03-FRCNN.mp4"):
        assert (tmp_path / "results" / "figures" / name).stat().st_size > 1000
    # Nothing to do on a second run.
    again = snakemake(tmp_path, "-n", "all", "--configfile", str(SMALL_CONFIG))
    assert job_counts(again.stdout) == {}, again.stdout[-2000:]


def test_a_changed_setting_reruns_only_what_depends_on_it(small_run):
    tmp_path = small_run

    # A preview setting reruns only the preview; a rendering setting reruns generation.
    def dry_run_with(section: str, key: str, value: object) -> dict[str, int]:
        edited_config = yaml.safe_load(SMALL_CONFIG.read_text())
        edited_config.setdefault(section, {})[key] = value
        edited = tmp_path / "edited.yaml"
        edited.write_text(yaml.safe_dump(edited_config))
        return job_counts(snakemake(tmp_path, "-n", "all", "--configfile", str(edited)).stdout)

    tracking, heads, tracklets = TRACKING_JOBS, HEAD_JOBS, TRACKLET_JOBS
    # Crops feed everything learnt, and the appearance trackers, not the motion tracker.
    from_crops = {"crops": 3, "identity_split": 1, "train_embedding": 1, "embed_features": 3,
                  **tracklets, **heads, "evaluate_single_shot": 1, "embed_detections": 1,
                  "track": 9, "interpolate": 3, "mot_metrics": 4, **tracking}
    assert dry_run_with("preview", "frames", 3) == {"preview": 1, "benchmark_table": 1,
                                                    "all": 1}
    assert dry_run_with("synth", "noise_sigma", 2.0) == {
        **from_crops, "synth_sequence": 3, "preview": 1, "track": 12, "mot_metrics": 5}
    assert dry_run_with("crops", "min_visibility", 0.5) == from_crops
    # A new embedding reruns features, heads, evaluations and the appearance trackers, but
    # not the tracklet sets (they index crops) nor the motion-only tracker.
    from_embedding = {"embed_features": 3, **heads, "evaluate_single_shot": 1,
                      "embed_detections": 1, "track": 9, "interpolate": 3, "mot_metrics": 4,
                      **tracking}
    assert dry_run_with("embedding", "epochs", 2) == {"train_embedding": 1, **from_embedding}
    # An inference-only setting rebuilds the crop and detection features (and what learns
    # from them) but not the model.
    assert dry_run_with("embedding", "inference_batch", 64) == from_embedding
    assert dry_run_with("embedding", "compile", "auto") == from_embedding
    from_heads = FROM_HEADS_JOBS
    assert dry_run_with("tracklets", "N", 2) == {**tracklets, **from_heads,
                                                 "evaluate_single_shot": 1}
    # The literal head trains evaluation.ablation_epochs, not head.epochs.
    assert dry_run_with("head", "epochs", 2) == {
        **from_heads, "train_reference_head": HEAD_JOBS["train_reference_head"] - 1,
        "evaluate_head": HEAD_JOBS["evaluate_head"] - 1}
    # Another run of the heads (head.seed) retrains every head, the reference ones too.
    assert dry_run_with("head", "seed", 1) == from_heads
    # One head's own setting reruns that head, its evaluation job and the tables; the
    # tracker's head (TR5) also reruns the msdoas tracker.
    after_tables = {"tables": 1, "roc_figures": 1, "benchmark_table": 1, "all": 1}
    one_head = {"train_head": 1, "evaluate_head": 1, **after_tables}
    assert dry_run_with("head", "per_set", {"TR3": {"lr": 0.1}}) == one_head
    # TR4's own settings also rerun the distance-set baseline and the LSTM head, which
    # train on TR4, not the paper's head (its lr is the paper's).
    assert dry_run_with("head", "per_set", {"TR4": {"lr": 0.1}}) == {
        **one_head, "train_reference_head": 2, "evaluate_head": 3}
    # TR5's epochs are not the literal head's (it trains on TR5 for ablation_epochs).
    assert dry_run_with("head", "per_set", {"TR5": {"epochs": 2}}) == {
        **one_head, "head_weights": 1, **MSDOAS_JOBS, **tracking}
    assert dry_run_with("head", "per_set", {"TR5": {"lr": 0.1}}) == {
        **one_head, "head_weights": 1, "train_reference_head": 1, "evaluate_head": 2,
        **MSDOAS_JOBS, **tracking}
    assert dry_run_with("evaluation", "ablation_epochs", 2) == {
        "train_reference_head": 1, "evaluate_head": 1, **after_tables}
    # A tracker setting reruns only tracking and its metrics; a variant's own setting
    # only that variant's track jobs.
    assert dry_run_with("tracker", "min_iou", 0.2) == {"track": 12, "interpolate": 3,
                                                       "mot_metrics": 5, **tracking}
    # An appearance key reruns only the variants that read it (not motion).
    assert dry_run_with("tracker", "reid_radius", 3.0) == {"track": 9, "interpolate": 3,
                                                           "mot_metrics": 4, **tracking}
    assert dry_run_with("tracker", "variant_settings", {"motion": {"max_cost": 0.8}}) == {
        "track": 3, "mot_metrics": 1, "mot_comparison": 1, "trackeval_export": 1,
        "benchmark_table": 1, "all": 1}  # the overlay shows msdoas: not rerun
    # Each job's settings are only what it reads (msdoas.settings): the overlay's frames
    # rerun the overlay alone.
    assert dry_run_with("tracker", "overlay_frames", 10) == {"tracking_overlay": 1,
                                                             "benchmark_table": 1, "all": 1}
    # A real sequence added to tracker.real_sequences adds its own jobs (its detection
    # features, three variants) and reruns the metric tables, nothing else.
    if (REAL_DATA / "TUD-Campus" / "seqinfo.ini").is_file():
        assert dry_run_with("tracker", "real_sequences", [str(REAL_DATA / "TUD-Campus")]) == {
            "embed_detections": 1, "track": 4, "interpolate": 1, "mot_metrics": 5,
            "mot_comparison": 1, "trackeval_export": 1, "benchmark_table": 1, "all": 1}
    # The offline variant's gap reruns its interpolate jobs (from the online track files as
    # they are) and its metrics, no track job; a variant added to it adds its own.
    assert dry_run_with("interpolation", "max_gap", 5) == {
        "interpolate": 3, "mot_metrics": 1, "mot_comparison": 1, "trackeval_export": 1,
        "benchmark_table": 1, "all": 1}
    assert dry_run_with("interpolation", "variants", ["msdoas", "motion"]) == {
        "interpolate": 3, "mot_metrics": 1, "mot_comparison": 1, "trackeval_export": 1,
        "benchmark_table": 1, "all": 1}
    # A detector's score thresholds rerun only that detector's copies (three variants).
    scores = yaml.safe_load(SMALL_CONFIG.read_text())["tracker"]["detector_scores"]
    assert dry_run_with("tracker", "detector_scores", {**scores, "DPM": [-0.5, 0.3]}) == {
        "track": 4, "interpolate": 1, "mot_metrics": 5, "mot_comparison": 1, "trackeval_export": 1,
        "benchmark_table": 1, "all": 1}


def test_code_edits_rerun_what_runs_the_edited_module(small_run):
    """A copy of the project with one module changed (Snakemake imports the package beside
    the Snakefile) reruns what runs that module; a comment, nothing."""
    tmp_path, tracking, tracklets = small_run, TRACKING_JOBS, TRACKLET_JOBS

    def dry_run_with_edited(module: str, addition: str) -> dict[str, int]:
        project = Path(tempfile.mkdtemp(prefix=f"edited-{module.replace('/', '-')}-",
                                        dir=tmp_path))
        for part in ("Snakefile", "config.yaml"):
            shutil.copy(PROJECT / part, project / part)
        for part in ("workflow", "msdoas"):
            shutil.copytree(PROJECT / part, project / part,
                            ignore=shutil.ignore_patterns("__pycache__"))
        with open(project / "msdoas" / f"{module}.py", "a") as handle:
            handle.write(addition)
        out = run_snakemake(tmp_path, "-n", "all", "--configfile", str(SMALL_CONFIG),
                            snakefile=project / "Snakefile")
        return job_counts(out.stdout)

    assert dry_run_with_edited("tracking/tracker", "\n# a comment\n") == {}
    assert dry_run_with_edited("tracking/tracker", "\nEDITED = True\n") == {
        "track": 12, "interpolate": 3, "mot_metrics": 5, **tracking}
    # boxes.py (IoU) is read by the synthetic detectors (merges, NMS), the tracker and the
    # metrics: everything from generation on; metrics/scoring.py by the metrics only (the
    # TrackEval export does not score).
    from_generation = dry_run_with_edited("boxes", "\nEDITED = True\n")
    assert from_generation["synth_sequence"] == 3 and from_generation["track"] == 12
    assert from_generation["mot_metrics"] == 5 and from_generation["train_head"] == 5
    assert dry_run_with_edited("metrics/scoring", "\nEDITED = True\n") == {
        "mot_metrics": 5, "mot_comparison": 1, "benchmark_table": 1, "all": 1}
    # tracklets.py: the sets, the heads that learn from them and their evaluations; the
    # trackers only through the retrained head.
    assert dry_run_with_edited("tracklets", "\nEDITED = True\n") == {
        **tracklets, **FROM_HEADS_JOBS, "evaluate_single_shot": 1}
    summary = pd.read_csv(tmp_path / "results" / "tracklets" / "summary.csv")
    assert summary["set"].tolist() == [f"{k}{i}" for k in ("TR", "VAL", "TS")
                                       for i in range(1, 6)]
    assert (summary["positives"] == summary["negatives"]).all()
    # A seed given on the command line is an integer and reruns everything.
    seeded = snakemake(tmp_path, "-n", "all", "--configfile", str(SMALL_CONFIG),
                       "--config", "seed=4")
    assert job_counts(seeded.stdout)["synth_sequence"] == 3


def test_tune_runs_on_the_small_run_and_its_winners_paste_into_the_config(small_run,
                                                                        tmp_path):
    shutil.copytree(small_run / "results", tmp_path / "results", symlinks=True)
    snakemake(tmp_path, "tune", "--configfile", str(SMALL_CONFIG))
    table = pd.read_csv(tmp_path / "results" / "tuning" / "tracker.csv",
                        keep_default_na=False)
    assert set(table["variant"]) == {"msdoas", "ssdoas", "motion"}
    assert (table.groupby("variant")["chosen"].sum() == 1).all()
    # (The small config's grid keys add to config.yaml's: Snakemake merges config files.)
    assert (table.groupby("variant").size() >= 3).all()
    best = yaml.safe_load((tmp_path / "results" / "tuning" / "best.yaml").read_text())
    edited = yaml.safe_load(SMALL_CONFIG.read_text())
    edited["tracker"].update(best["tracker"])
    (tmp_path / "tuned.yaml").write_text(yaml.safe_dump(edited))
    rerun = job_counts(snakemake(tmp_path, "-n", "tune", "all", "--configfile",
                                 str(tmp_path / "tuned.yaml")).stdout)
    # The winners change track jobs (those whose variant's settings changed) and what reads
    # them, never the search (tune starts from the shared settings) nor anything learnt.
    assert "tune_tracker" not in rerun
    assert set(rerun) <= {"track", "interpolate", "mot_metrics", "mot_comparison",
                          "trackeval_export",
                          "tracking_overlay", "benchmark_table", "all"}
    log = (tmp_path / "results" / "logs" / "tuning" / "msdoas.log").read_text()
    assert "trial 0 (the configured settings)" in log


def test_nested_command_line_overrides_reach_the_jobs(tmp_path):
    """``--config tracker='{iou_threshold: 0.6}'`` (Snakemake hands the nested value over
    as the string '0.6') is parsed as the schema's number and reaches the track jobs; a
    variant's own value (``tracker.variant_settings``) is set the same way, one level down."""
    target = "results/tracking/msdoas/SYN-08-FRCNN.txt"
    out = snakemake(tmp_path, "-n", "-p", target, "--config",
                    "tracker={iou_threshold: 0.6, reid: false}")
    assert '"iou_threshold": 0.6' in out.stdout and '"reid": false' in out.stdout
    quoted = snakemake(tmp_path, "-n", "-p", target, "--config",
                       'tracker={"variant_settings": {"msdoas": {"max_age": "12"}}}')
    # The variant's other values (config.yaml's) stay as they are.
    weight = yaml.safe_load((PROJECT / "config.yaml").read_text())[
        "tracker"]["variant_settings"]["msdoas"]["appearance_weight"]
    assert '"max_age": 12' in quoted.stdout
    assert f'"appearance_weight": {weight}' in quoted.stdout


def _track_settings(output: str, variant: str) -> dict:
    """The --settings JSON of the dry-run track job of ``variant`` (``-p`` output)."""
    import json
    import shlex
    for line in output.splitlines():
        if "msdoas track " in line and f"--variant {variant} " in line:
            words = shlex.split(line.strip())
            return json.loads(words[words.index("--settings") + 1])
    raise AssertionError(f"no {variant} track job in:\n{output[-2000:]}")


@pytest.mark.parametrize("given", ["tracker={appearance_weight: 0.55}",
                                   'tracker={"appearance_weight": 0.55}'])
def test_a_shared_command_line_value_is_never_shadowed_by_variant_settings(tmp_path, given):
    """config.yaml's variant_settings set msdoas's and ssdoas's appearance_weight; a shared
    value given on the command line (YAML or JSON quoting) acts on both, and says so."""
    targets = [f"results/tracking/{v}/SYN-08-FRCNN.txt" for v in ("msdoas", "ssdoas")]
    out = snakemake(tmp_path, "-n", "-p", *targets, "--config", given)
    for variant in ("msdoas", "ssdoas"):
        assert _track_settings(out.stdout, variant)["appearance_weight"] == 0.55
    assert "tracker.appearance_weight: 0.55 (given) applies to msdoas too" in out.stderr
    own = snakemake(tmp_path, "-n", "-p", *targets, "--config", given[:-1] +
                    ", variant_settings: {msdoas: {appearance_weight: 0.45}}}")
    assert _track_settings(own.stdout, "msdoas")["appearance_weight"] == 0.45
    assert _track_settings(own.stdout, "ssdoas")["appearance_weight"] == 0.55


def _tiny_real_root(root: Path, frames: int = 8) -> Path:
    """A MOTChallenge root as downloaded, ``train/TINY-01`` only (blank frames, two people)."""
    import cv2
    import numpy as np
    folder = root / "train" / "TINY-01"
    (folder / "img1").mkdir(parents=True)
    (folder / "gt").mkdir()
    (folder / "det").mkdir()
    (folder / "seqinfo.ini").write_text(
        "[Sequence]\nname=TINY-01\nimDir=img1\nframeRate=10\n"
        f"seqLength={frames}\nimWidth=160\nimHeight=120\nimExt=.jpg\n")
    for frame in range(1, frames + 1):
        cv2.imwrite(str(folder / "img1" / f"{frame:06d}.jpg"), np.zeros((120, 160, 3), np.uint8))
    rows = [(f, i, 10 + 60 * i + f, 20, 30, 60) for f in range(1, frames + 1) for i in (1, 2)]
    (folder / "gt" / "gt.txt").write_text(
        "".join(f"{f},{i},{x},{y},{w},{h},1,1,1.0\n" for f, i, x, y, w, h in rows))
    (folder / "det" / "det.txt").write_text(
        "".join(f"{f},-1,{x},{y},{w},{h},0.9\n" for f, _, x, y, w, h in rows))
    return root


def test_a_bad_input_line_and_its_fix_reach_the_console(tmp_path):
    """A corrupted gt.txt line fails its job; the console (not only the job's log) shows
    the reader's ``file:line: problem. Fix: ...`` line (profiles/default: show-failed-logs)."""
    root = _tiny_real_root(tmp_path / "MOT")
    gt = root / "train" / "TINY-01" / "gt" / "gt.txt"
    lines = gt.read_text().splitlines()
    fields = lines[4].split(",")
    fields[2] = "abc"
    lines[4] = ",".join(fields)
    gt.write_text("\n".join(lines) + "\n")
    config = tmp_path / "real.yaml"
    config.write_text(yaml.safe_dump({"dataset": {"root": str(root), "splits": ["train"]}}))
    out = snakemake(tmp_path, "results/crops/TINY-01.parquet", "--configfile", str(config),
                    check=False)
    console = out.stdout + out.stderr
    assert out.returncode != 0
    problem = re.search(r"gt\.txt:5: column 3 \(x\) is 'abc', not a number\. Fix: .+", console)
    assert problem, console[-3000:]
    assert str(gt) in console


def test_paths_with_spaces_and_quotes_run(tmp_path, real_root):
    """Every path a rule passes is quoted: a dataset root and a tracked sequence folder whose
    names have a space and a quote, from a checkout whose path has a space."""
    project = tmp_path / "check out"
    project.mkdir()
    for part in ("Snakefile", "config.yaml"):
        shutil.copy(PROJECT / part, project / part)
    for part in ("workflow", "msdoas"):
        shutil.copytree(PROJECT / part, project / part,
                        ignore=shutil.ignore_patterns("__pycache__"))
    root = tmp_path / "my data's"
    for name in ("TUD-Campus", "TUD-Stadtmitte"):
        shutil.copytree(real_root / name, root / "train" / name)
    config = tmp_path / "spaces.yaml"
    config.write_text(yaml.safe_dump({
        "dataset": {"root": str(root), "splits": ["train"]},
        "preview": {"sequences": 1, "frames": 2},
        "tracker": {"splits": ["test"], "variants": ["motion"]}}))
    workdir = tmp_path / "work dir"
    workdir.mkdir()
    targets = ["results/preview/TUD-Campus.jpg", "results/crops/TUD-Stadtmitte.parquet",
               "results/splits/identities.parquet", "results/tables/mot_motion.csv"]
    run_snakemake(workdir, *targets, "--configfile", str(config),
                  snakefile=project / "Snakefile")
    for target in targets:
        assert (workdir / target).stat().st_size > 0, target
    table = pd.read_csv(workdir / "results" / "tables" / "mot_motion.csv", index_col=0)
    assert "TUD-Campus" in table.index and table.loc["OVERALL", "MOTA"] > 0.3


def test_a_downloaded_layout_with_test_sequences_without_gt_runs(tmp_path, real_root):
    """MOT17 as downloaded: test/ sequences have no gt. Nothing requires a gt file a
    sequence does not have: such a sequence is previewed (its detections) and tracked,
    while crops, the split and everything learnt come from the sequences with gt."""
    root = _downloaded_layout(tmp_path, real_root)
    config = tmp_path / "downloaded.yaml"
    config.write_text(yaml.safe_dump({"dataset": {"root": str(root)},
                                      "preview": {"sequences": 3, "frames": 2}}))
    out = snakemake(tmp_path, "-n", "all", "--configfile", str(config))
    counts = job_counts(out.stdout)
    assert counts["crops"] == 2 and counts["embed_features"] == 2  # the sequences with gt
    # The half protocol (auto: no test sequence has gt): the two train sequences' second
    # halves and MOT17-02 are tracked, four variants each (ssdoas@msdoas too).
    assert counts["preview"] == 3 and counts["track"] == 12
    assert "results/crops/MOT17-02.parquet" not in out.stdout
    # one zip per variant (the offline one too, not ssdoas@msdoas), of the sequences
    # without gt
    assert counts["submission"] == 4
    preview = "results/preview/MOT17-02-FRCNN.jpg"
    snakemake(tmp_path, preview, "--configfile", str(config))
    assert (tmp_path / preview).stat().st_size > 10_000


def _downloaded_layout(tmp_path: Path, real_root: Path) -> Path:
    """A MOT17-like root as downloaded: TUD-Campus and TUD-Stadtmitte in train/ (gt),
    MOT17-02-FRCNN (the 4-frame sample) in test/ without gt."""
    root = tmp_path / "MOT17"
    for name in ("TUD-Campus", "TUD-Stadtmitte"):
        shutil.copytree(real_root / name, root / "train" / name)
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", root / "test" / "MOT17-02-FRCNN")
    shutil.rmtree(root / "test" / "MOT17-02-FRCNN" / "gt")
    return root


def test_a_real_root_tracks_with_the_settings_tuned_on_its_learning_halves(tmp_path,
                                                                          real_root):
    """use_tuned auto: each track job of a real root takes its variant's tune table (chosen
    on the learning halves) and passes it on; use_tuned false tracks with config.yaml's."""
    config = tmp_path / "downloaded.yaml"
    config.write_text(yaml.safe_dump({"dataset": {"root": str(_downloaded_layout(tmp_path,
                                                                                  real_root))}}))
    out = snakemake(tmp_path, "-n", "-p", "all", "--configfile", str(config))
    assert job_counts(out.stdout)["tune_tracker"] == 3
    # 3 tracked copies, msdoas and ssdoas@msdoas
    assert out.stdout.count("--tuned results/tuning/msdoas.csv") == 6
    off = snakemake(tmp_path, "-n", "-p", "all", "--configfile", str(config),
                    "--config", "tracker={use_tuned: false}")
    assert "tune_tracker" not in job_counts(off.stdout) and "--tuned" not in off.stdout


def test_the_half_protocol_runs_end_to_end_on_real_sequences(tmp_path, real_root):
    """MOT17 val-half on real sequences with the small settings: learn from the first
    halves, track and score the second halves (IDP/IDR in the table), submit the test
    sequence without gt."""
    root = _downloaded_layout(tmp_path, real_root)
    config = yaml.safe_load(SMALL_CONFIG.read_text())
    config["dataset"] = {"root": str(root), "splits": ["train", "test"], "protocol": "auto"}
    config["preview"] = {"sequences": 1, "frames": 2}
    (tmp_path / "half.yaml").write_text(yaml.safe_dump(config))
    snakemake(tmp_path, "all", "--configfile", str(tmp_path / "half.yaml"))
    results = tmp_path / "results"
    # Crops only from the first halves (TUD-Campus: 71 frames, 1..36 learnt, 37..71 tracked).
    crops = pd.read_parquet(results / "crops" / "TUD-Campus.parquet", columns=["frame"])
    assert crops["frame"].max() <= 36
    tracked = pd.read_csv(results / "tracking" / "msdoas" / "TUD-Campus.txt", header=None)
    assert tracked[0].min() >= 37 and tracked[0].max() <= 71
    table = pd.read_csv(results / "tables" / "mot_msdoas.csv", index_col=0)
    assert list(table.index) == ["TUD-Campus", "TUD-Stadtmitte", "OVERALL"]
    assert {"IDP", "IDR", "IDF1", "HOTA"} <= set(table.columns)
    assert table[["IDP", "IDR"]].notna().all().all() and (table["GT"] > 0).all()
    # The gt cut to the tracked halves: every gt row of the export lies there.
    export = results / "trackeval" / "gt" / "mot_challenge" / "MOT17-tracked"
    gt = pd.read_csv(export / "TUD-Campus" / "gt" / "gt.txt", header=None)
    assert gt[0].min() >= 37
    import zipfile
    with zipfile.ZipFile(results / "submission" / "msdoas.zip") as packed:
        assert packed.namelist() == ["MOT17-02-FRCNN.txt"]
