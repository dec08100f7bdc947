"""The Snakemake workflow: its DAG on the default, a real root, and a small real run."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from conftest import PROJECT, SMALL_CONFIG


def snakemake(workdir: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "snakemake", "-s", str(PROJECT / "Snakefile"),
               "--directory", str(workdir), "--cores", "2", *args]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if check and result.returncode != 0:
        raise AssertionError(f"snakemake failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return result


def job_counts(output: str) -> dict[str, int]:
    """Parse the 'Job stats' table of a dry run."""
    counts = {}
    table = output.split("Job stats:", 1)[1] if "Job stats:" in output else ""
    for line in table.splitlines():
        match = re.match(r"^(\w+)\s+(\d+)$", line.strip())
        if match and match[1] != "total":
            counts[match[1]] = int(match[2])
    return counts


def test_default_dry_run_plans_one_job_per_sequence(tmp_path):
    out = snakemake(tmp_path, "-n", "all")
    counts = job_counts(out.stdout)
    assert counts == {"synth_sequence": 14, "preview": 2, "crops": 14, "identity_split": 1,
                      "train_embedding": 1, "embed_features": 14, "tracklets": 15,
                      "tracklet_summary": 1, "all": 1}, out.stdout[-2000:]


def test_a_real_root_runs_with_no_generation(tmp_path, real_root):
    config = tmp_path / "real.yaml"
    config.write_text(yaml.safe_dump({"dataset": {"root": str(real_root), "splits": ["train"]},
                                      "preview": {"sequences": 3, "frames": 2}}))
    out = snakemake(tmp_path, "-n", "all", "--configfile", str(config))
    assert "synth_sequence" not in out.stdout
    counts = job_counts(out.stdout)
    assert counts["crops"] == 3 and counts["embed_features"] == 3 and counts["preview"] == 3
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


def test_small_run_then_incremental_rebuilds(tmp_path):
    snakemake(tmp_path, "all", "--configfile", str(SMALL_CONFIG))
    root = tmp_path / "results" / "data" / "SYN17"
    assert sorted(p.name for p in (root / "train").iterdir()) == [
        f"SYN-0{i}-{d}" for i in (1, 2) for d in ("DPM", "FRCNN", "SDP")]
    assert (tmp_path / "results" / "preview" / "SYN-01-FRCNN.jpg").is_file()
    assert (tmp_path / "results" / "logs" / "synth" / "train-SYN-01.log").read_text()
    features = pd.read_parquet(tmp_path / "results" / "features" / "SYN-01.parquet")
    assert len(features["feature"].iloc[0]) == 1000
    assert set(features["split"]) <= {"train", "val"}
    assert (tmp_path / "results" / "embedding" / "model.pt").stat().st_size > 0
    # Nothing to do on a second run.
    again = snakemake(tmp_path, "-n", "all", "--configfile", str(SMALL_CONFIG))
    assert job_counts(again.stdout) == {}, again.stdout[-2000:]
    # A preview setting reruns only the preview; a rendering setting reruns generation.
    def dry_run_with(section: str, key: str, value: object) -> dict[str, int]:
        edited_config = yaml.safe_load(SMALL_CONFIG.read_text())
        edited_config[section][key] = value
        edited = tmp_path / "edited.yaml"
        edited.write_text(yaml.safe_dump(edited_config))
        return job_counts(snakemake(tmp_path, "-n", "all", "--configfile", str(edited)).stdout)

    tracklets = {"tracklets": 15, "tracklet_summary": 1}
    downstream = {"crops": 3, "identity_split": 1, "train_embedding": 1, "embed_features": 3,
                  **tracklets}
    assert dry_run_with("preview", "frames", 3) == {"preview": 1, "all": 1}
    assert dry_run_with("synth", "noise_sigma", 2.0) == {"synth_sequence": 3, "preview": 1,
                                                          "all": 1, **downstream}
    assert dry_run_with("crops", "min_visibility", 0.5) == {"all": 1, **downstream}
    assert dry_run_with("embedding", "epochs", 2) == {"train_embedding": 1,
                                                     "embed_features": 3, "all": 1}
    assert dry_run_with("embedding", "inference_batch", 64) == {"embed_features": 3, "all": 1}
    # A new embedding leaves the tracklet sets (they index crops) alone.
    assert dry_run_with("tracklets", "N", 2) == {**tracklets, "all": 1}
    # One more test sequence adds its own jobs; the split changes, so training reruns.
    assert dry_run_with("synth", "test_sequences", 2) == {
        "synth_sequence": 1, "crops": 1, "identity_split": 1, "train_embedding": 1,
        "embed_features": 4, "all": 1, **tracklets}
    summary = pd.read_csv(tmp_path / "results" / "tracklets" / "summary.csv")
    assert summary["set"].tolist() == [f"{k}{i}" for k in ("TR", "VAL", "TS")
                                       for i in range(1, 6)]
    assert (summary["positives"] == summary["negatives"]).all()
    # A seed given on the command line is an integer and reruns everything.
    seeded = snakemake(tmp_path, "-n", "all", "--configfile", str(SMALL_CONFIG),
                       "--config", "seed=4")
    assert job_counts(seeded.stdout)["synth_sequence"] == 3
