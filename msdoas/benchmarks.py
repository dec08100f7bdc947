"""Gather Snakemake ``benchmark:`` records into one table of where the time and memory go.

Every rule that does real work writes ``results/benchmarks/<rule>/<job>.tsv`` (Snakemake's
format: ``s``, ``max_rss`` in MB, ``cpu_time``, ...). This module reads them back, one row per
job, and sums them per rule so a user sees which stage to speed up first.

Table ``results/tables/benchmarks.csv`` (one row per rule, then a ``TOTAL`` row):

========== ======= ==============================================================
column     dtype   meaning
========== ======= ==============================================================
rule       str     Snakemake rule (``TOTAL`` for the sum over all rules)
jobs       int     number of job records found
wall_s     float   summed wall seconds of those jobs
cpu_s      float   summed CPU seconds (user + system) of those jobs
max_job_s  float   the longest single job, in wall seconds
max_rss_mb float   the largest resident set of any one job, in MB
span_s     float   first job start to last job end, from the record files' times
========== ======= ==============================================================

``span_s`` approximates the pipeline's wall time when all records come from one run
started on an empty ``results/``; after partial reruns it covers the older records too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from msdoas.atomic import atomic_path, write_text_atomic
from msdoas.errors import MsdoasError

@dataclass(frozen=True)
class JobRecord:
    rule: str
    job: str
    wall_s: float
    cpu_s: float
    max_rss_mb: float
    end_time: float


def rule_of(relative: str) -> str:
    """The rule of a record ``<rule>/<job>.tsv``: every rule writes its records under a
    folder named after itself (``results/benchmarks/<rule>/``), so no table can drift."""
    return relative.split("/", 1)[0]


def read_records(root: str | Path) -> list[JobRecord]:
    """One record per benchmark file (the last line: Snakemake appends on ``repeat``)."""
    root = Path(root)
    records = []
    for path in sorted(root.rglob("*.tsv")):
        relative = path.relative_to(root).as_posix()
        try:
            table = pd.read_csv(path, sep="\t")
            row = table.iloc[-1]
            wall = float(row["s"])
        except (ValueError, KeyError, IndexError, pd.errors.ParserError) as exc:
            raise MsdoasError(f"{path}: not a Snakemake benchmark record ({exc}); delete it "
                              "and rerun its rule") from exc
        rss = pd.to_numeric(row.get("max_rss", float("nan")), errors="coerce")
        cpu = pd.to_numeric(row.get("cpu_time", float("nan")), errors="coerce")
        records.append(JobRecord(rule_of(relative), relative.removesuffix(".tsv"), wall,
                                 float(cpu), float(rss), path.stat().st_mtime))
    return records


def summarise(records: list[JobRecord]) -> pd.DataFrame:
    columns = ["rule", "jobs", "wall_s", "cpu_s", "max_job_s", "max_rss_mb", "span_s"]
    if not records:
        return pd.DataFrame(columns=columns)
    jobs = pd.DataFrame([r.__dict__ for r in records])
    jobs["start_time"] = jobs["end_time"] - jobs["wall_s"]

    def aggregate(group: pd.DataFrame, name: str) -> dict:
        return {"rule": name, "jobs": len(group), "wall_s": group["wall_s"].sum(),
                "cpu_s": group["cpu_s"].sum(), "max_job_s": group["wall_s"].max(),
                "max_rss_mb": group["max_rss_mb"].max(),
                "span_s": group["end_time"].max() - group["start_time"].min()}

    rows = [aggregate(group, rule) for rule, group in jobs.groupby("rule", sort=False)]
    rows.sort(key=lambda r: -r["wall_s"])
    rows.append(aggregate(jobs, "TOTAL"))
    table = pd.DataFrame(rows, columns=columns)
    return table.round({"wall_s": 1, "cpu_s": 1, "max_job_s": 1, "max_rss_mb": 0, "span_s": 1})


def to_markdown(table: pd.DataFrame) -> str:
    header = "| " + " | ".join(table.columns) + " |"
    lines = [header, "|" + "---|" * len(table.columns)]
    for row in table.itertuples(index=False):
        lines.append("| " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def write_table(root: str | Path, out_csv: str | Path, out_md: str | Path) -> pd.DataFrame:
    table = summarise(read_records(root))
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    write_text_atomic(out_md, to_markdown(table))
    return table
