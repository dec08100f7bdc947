"""The benchmark table (msdoas.benchmarks) and the rules' benchmark records: every record
lies under ``results/benchmarks/<rule>/``, so the table names each rule without a lookup."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from msdoas import benchmarks
from msdoas.errors import MsdoasError

PROJECT = Path(__file__).resolve().parent.parent
RULES = PROJECT / "workflow" / "rules"
BENCHMARKS_ROOT = "results/benchmarks/"


def _record(path: Path, seconds: float, rss: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load"
                    f"\tcpu_time\n{seconds}\t0:00:01\t{rss}\t1\t1\t1\t0\t0\t50\t{seconds / 2}\n")


def test_benchmark_table_sums_per_rule(tmp_path):
    root = tmp_path / "benchmarks"
    _record(root / "track" / "msdoas" / "SYN-08-DPM.tsv", 2.0, 300.0)
    _record(root / "track" / "motion" / "SYN-08-DPM.tsv", 1.0, 100.0)
    _record(root / "mot_metrics" / "msdoas.tsv", 5.0, 200.0)
    _record(root / "train_reference_head" / "concat-TR5.tsv", 7.0, 900.0)
    _record(root / "train_head" / "TR1.tsv", 3.0, 800.0)
    table = benchmarks.write_table(root, tmp_path / "b.csv", tmp_path / "b.md")
    rows = table.set_index("rule")
    assert rows.loc["track", "jobs"] == 2 and rows.loc["track", "wall_s"] == 3.0
    assert rows.loc["track", "max_rss_mb"] == 300.0 and rows.loc["track", "cpu_s"] == 1.5
    assert rows.loc["mot_metrics", "jobs"] == 1
    assert rows.loc["train_reference_head", "wall_s"] == 7.0
    assert rows.loc["train_head", "wall_s"] == 3.0
    assert table["rule"].iloc[-1] == "TOTAL" and rows.loc["TOTAL", "wall_s"] == 18.0
    assert table["rule"].tolist()[:2] == ["train_reference_head", "mot_metrics"]  # slowest first
    assert pd.read_csv(tmp_path / "b.csv").shape == table.shape
    assert "| train_reference_head | 1 | 7.0 |" in (tmp_path / "b.md").read_text()
    (root / "broken.tsv").write_text("not a record\n")
    with pytest.raises(MsdoasError, match="broken.tsv: not a Snakemake benchmark record"):
        benchmarks.read_records(root)


def test_rule_of_is_the_first_folder():
    assert benchmarks.rule_of("track/msdoas/SYN-08-DPM.tsv") == "track"
    assert benchmarks.rule_of("train_reference_head/concat-TR5.tsv") == "train_reference_head"
    records = benchmarks.summarise([])
    assert records.empty and "rule" in records.columns


RULE = re.compile(r"^[ \t]*rule[ \t]+(\w+)[ \t]*:", re.M)
BENCHMARK = re.compile(r"^[ \t]*benchmark[ \t]*:[ \t]*(?:\n[ \t]*)?(?:r?[\"'])([^\"']+)[\"']",
                       re.M)


def rule_benchmarks() -> dict[str, str | None]:
    """Each rule of workflow/rules/*.smk and its benchmark path (None: it has none)."""
    found: dict[str, str | None] = {}
    for path in sorted(RULES.glob("*.smk")):
        text = path.read_text()
        headers = list(RULE.finditer(text))
        for k, header in enumerate(headers):
            end = headers[k + 1].start() if k + 1 < len(headers) else len(text)
            benchmark = BENCHMARK.search(text, header.end(), end)
            assert header[1] not in found, f"rule {header[1]} defined twice"
            found[header[1]] = benchmark[1] if benchmark else None
    return found


def test_every_rule_writes_its_benchmark_under_its_own_name():
    found = rule_benchmarks()
    with_records = {rule: path for rule, path in found.items() if path is not None}
    # The parser sees rules inside `if` blocks too (synth_sequence, tracking_overlay).
    assert {"synth_sequence", "crops", "identity_split", "train_embedding", "embed_features",
            "tracklets", "tracklet_summary", "train_head", "train_reference_head",
            "evaluate_head", "evaluate_single_shot", "tables", "roc_figures",
            "embed_detections", "track", "mot_metrics", "mot_comparison",
            "tracking_overlay", "preview"} <= set(with_records)
    wrong = {rule: path for rule, path in with_records.items()
             if not path.startswith(f"{BENCHMARKS_ROOT}{rule}/")}
    assert not wrong, f"benchmark records outside results/benchmarks/<rule>/: {wrong}"
    # And the table reads each record back as its rule.
    for rule, path in with_records.items():
        relative = re.sub(r"\{[^}]*\}", "x", path.removeprefix(BENCHMARKS_ROOT))
        assert benchmarks.rule_of(relative) == rule, path
