"""Refresh the generated parts of the docs from a run's ``results/``.

    python docs/refresh.py --results results [--wall "24 min 10 s"] [--note "fresh clone"]

Each generated part of README.md, docs/results.md and docs/performance.md sits between
``<!-- BEGIN generated:NAME -->`` and ``<!-- END generated:NAME -->``; only those blocks are
replaced, the prose around them is kept. NAME says where a block comes from:

- ``accuracy``, ``f1``, ``auc``, ``mot_comparison``, ``benchmarks``, ``mot_<variant>``:
  ``results/tables/NAME.md`` (made by ``snakemake all``; a missing one is an error and
  nothing is written);
- ``tracklets`` (``results/tracklets/summary.csv``), ``tuning``
  (``results/tuning/tracker.md``, ``snakemake tune``), ``transfer``
  (``results/tuning/transfer.md``, ``snakemake transfer``), ``realism``
  (``results/bench/realism.md``, ``bench/realism.py``) and the peers tables ``peers``,
  ``peers_tud`` and ``peers_half`` (``results/bench/{,tud/,half/}peers.md``,
  ``bench/peers.py --out results/bench/...``): optional, a missing file leaves its block
  as it is and says so;
- ``heads_summary`` and ``tracking_summary``: the README's small tables, from
  ``results/tables/accuracy.csv`` and ``results/tables/mot_comparison.csv``;
- ``run``: the run the numbers come from: the date, the commit, the CPU, whether it computes
  bf16 natively (the project's own ``bf16: auto`` decision), hence the numeric mode of the
  learning stages, and the optional ``--wall`` and ``--note``.

Stdlib and the project's own modules only; every file is written atomically.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

from msdoas.atomic import write_bytes_atomic, write_text_atomic

PROJECT = Path(__file__).resolve().parent.parent
DOCS = ("README.md", "docs/results.md", "docs/performance.md")
BLOCK = re.compile(r"(?P<begin><!-- BEGIN generated:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)"
                   r"(?P<end><!-- END generated:(?P=name) -->)", re.S)
TABLES = ("accuracy", "f1", "auc", "mot_comparison", "benchmarks")
OPTIONAL = {"tracklets": "tracklets/summary.csv", "tuning": "tuning/tracker.md",
            "peers": "bench/peers.md", "realism": "bench/realism.md",
            "transfer": "tuning/transfer.md", "peers_tud": "bench/tud/peers.md",
            "peers_half": "bench/half/peers.md"}
SUMMARIES = {"heads_summary": "tables/accuracy.csv",
             "tracking_summary": "tables/mot_comparison.csv"}
#: figures the docs show, copied from results/ into docs/figures/ (results/ is never committed)
FIGURES = {"transfer.png": "tuning/transfer.png", "realism.png": "bench/realism.png"}
#: the heads the README shows: the rows whose label starts so
HEAD_ROWS = ("TR4", "TR5", "SS-DoAS", "default + the LSTM", "paper architecture")


class RefreshError(Exception):
    """A required results file is missing, or a doc's markers do not pair up."""


# --------------------------------------------------------------------------- sources


def source_of(name: str) -> tuple[str, bool] | None:
    """(path under results/, required) of a block, or None for ``run`` / an unknown name."""
    if name in TABLES or name.startswith("mot_"):
        return f"tables/{name}.md", True
    if name in OPTIONAL:
        return OPTIONAL[name], False
    if name in SUMMARIES:
        return SUMMARIES[name], True
    return None


def markdown_file(path: Path, shown: str) -> str:
    """A results Markdown file; its leading ``# title`` becomes a caption naming the file."""
    lines = path.read_text(encoding="utf-8").strip().splitlines()
    if lines and lines[0].startswith("# "):
        rest = lines[1:]
        while rest and not rest[0].strip():
            rest = rest[1:]
        lines = [f"*{lines[0][2:].strip()}* (`{shown}`)", "", *rest]
    return "\n".join(lines) + "\n"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def csv_table(path: Path, shown: str) -> str:
    with open(path, newline="", encoding="utf-8") as handle:
        header, *rows = list(csv.reader(handle))
    return f"`{shown}`:\n\n" + table(header, rows)


def _head_label(model: str) -> str:
    """A README row label: the head's name, with its training set where it is a reference."""
    if model.startswith("SS"):
        return "SS-DoAS (single-shot)"
    if model.startswith("TR"):
        return model.split(" (")[0]
    return model


def heads_summary(path: Path) -> str:
    """Max accuracy [%] of TR4, TR5 and the single-shot baseline on every test set."""
    rows = [r for r in csv_rows(path) if r["model"].startswith(HEAD_ROWS)]
    tests = [c for c in (rows[0] if rows else {}) if re.fullmatch(r"TS\d+", c)]
    body = [[_head_label(r["model"])]
            + [f"{float(r[t]):.2f}" if r[t] else "" for t in tests] for r in rows]
    return table(["head", *tests], body)


def tracking_summary(path: Path) -> str:
    """HOTA, IDF1, MOTA and IDsw of every reported variant, all test sequences combined."""
    from msdoas.tracking.interpolation import INTERPOLATED_SUFFIX
    body = []
    for r in csv_rows(path):
        name = r["tracker"] + (" (offline)" if r["tracker"].endswith(INTERPOLATED_SUFFIX)
                               else "")
        body.append([name, *(f"{100 * float(r[k]):.1f}" for k in ("HOTA", "IDF1", "MOTA")),
                     f"{int(float(r['IDsw'])):,}"])
    return table(["tracker", "HOTA", "IDF1", "MOTA", "IDsw"], body)


def render(name: str, path: Path, results: Path) -> str:
    shown = f"results/{path.relative_to(results).as_posix()}"
    if name == "heads_summary":
        return heads_summary(path)
    if name == "tracking_summary":
        return tracking_summary(path)
    if path.suffix == ".csv":
        return csv_table(path, shown)
    return markdown_file(path, shown)


# --------------------------------------------------------------------------- the run


def git_commit(where: Path) -> str:
    """The short commit of the checkout at ``where`` (or the project's), marked if dirty."""
    for folder in (where, PROJECT):
        try:
            head = subprocess.run(["git", "-C", str(folder), "rev-parse", "--short", "HEAD"],
                                  capture_output=True, text=True, check=True).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(folder), "status", "--porcelain",
                                    "--untracked-files=no"], capture_output=True, text=True,
                                   check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            continue
        return f"`{head}`" + (" (with uncommitted changes)" if dirty else "")
    return "unknown"


#: the vector extensions that decide the fp32 and bf16 kernels, widest first
SIMD_FLAGS = ("amx_bf16", "avx512_bf16", "avx512f", "avx2")


def cpu_name() -> str:
    """The CPU's model name, with its cores and widest vector extensions (the fp32 kernels
    differ between AVX2 and AVX-512 CPUs, the bf16 ones need AVX512-BF16 or AMX)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine() or "unknown"
    name = next((line.split(":", 1)[1].strip() for line in text.splitlines()
                 if line.startswith("model name")), platform.machine())
    flags = set(next((line.split(":", 1)[1].split() for line in text.splitlines()
                      if line.startswith("flags")), []))
    simd = [flag for flag in SIMD_FLAGS if flag in flags]
    return f"{name}, {os.cpu_count()} cores, {', '.join(simd) or 'no AVX2'}"


def native_bf16() -> bool:
    """The project's own ``bf16: auto`` decision for the CPU (msdoas.modelio.use_bf16)."""
    import torch

    from msdoas.modelio import use_bf16
    return use_bf16("auto", torch.device("cpu"))


def run_block(results: Path, sources: list[Path], wall: str | None, note: str | None) -> str:
    stamps = [p.stat().st_mtime for p in sources if p.is_file()]
    day = datetime.date.fromtimestamp(max(stamps)) if stamps else datetime.date.today()
    bf16 = native_bf16()
    mode = ("bf16 autocast (`bf16: auto`, native bf16: AVX512-BF16/AMX)" if bf16 else
            "fp32 (`bf16: auto`, no native bf16 on this CPU)")
    lines = [f"- date: {day.isoformat()} (the newest results file read)",
             f"- commit: {git_commit(results.resolve().parent)}",
             f"- CPU: {cpu_name()}",
             f"- numeric mode of the learning stages: {mode}"]
    if wall:
        lines.append(f"- wall time: {wall}")
    if note:
        lines.append(f"- note: {note}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the docs


def block_names(doc: Path) -> list[str]:
    """The generated blocks of ``doc``, in order; every marker must belong to one."""
    text = doc.read_text(encoding="utf-8")
    names = [match["name"] for match in BLOCK.finditer(text)]
    if len(re.findall(r"<!-- (?:BEGIN|END) generated:", text)) != 2 * len(names):
        raise RefreshError(f"{doc}: a BEGIN or END generated marker has no partner "
                           "(each block: BEGIN generated:NAME, then END generated:NAME)")
    return names


def plan(docs: list[Path], results: Path) -> tuple[dict[str, Path | None], list[str]]:
    """Each block name of the docs with its source (None: optional and missing), and the
    messages to print; raises RefreshError naming every required file missing."""
    sources: dict[str, Path | None] = {}
    messages: list[str] = []
    missing: list[str] = []
    for doc in docs:
        for name in block_names(doc):
            found = source_of(name)
            if name in sources or found is None:
                if found is None and name != "run":
                    messages.append(f"{doc}: unknown block {name!r} left as it is")
                continue
            path = results / found[0]
            if path.is_file():
                sources[name] = path
            elif found[1]:
                missing.append(str(path))
            else:
                sources[name] = None
                messages.append(f"{name}: {path} not found (optional): block left as it is")
    if missing:
        raise RefreshError("required results missing (run `snakemake --cores 2 all` "
                           "first): " + ", ".join(sorted(set(missing))))
    return sources, messages


def replace_blocks(text: str, contents: dict[str, str]) -> tuple[str, list[str]]:
    """``text`` with every block named in ``contents`` replaced; the names replaced."""
    done = []

    def swap(match: re.Match) -> str:
        name = match["name"]
        if name not in contents:
            return match[0]
        done.append(name)
        return match["begin"] + contents[name] + match["end"]

    return BLOCK.sub(swap, text), done


def copy_figures(results: Path, into: Path) -> list[str]:
    """Copy the docs' figures (``FIGURES``) that ``results`` has into ``into``."""
    messages = []
    for name, source in FIGURES.items():
        path = results / source
        if path.is_file():
            into.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(into / name, path.read_bytes())
            messages.append(f"{into / name}: copied from {path}")
    return messages


def refresh(docs: list[Path], results: Path, wall: str | None = None,
            note: str | None = None, figures: Path | None = None) -> list[str]:
    """Refresh every generated block of ``docs`` from ``results`` (and the figures into
    ``figures``); the messages printed."""
    sources, messages = plan(docs, results)
    contents = {name: render(name, path, results) for name, path in sources.items() if path}
    contents["run"] = run_block(results, [p for p in sources.values() if p], wall, note)
    for doc in docs:
        text, done = replace_blocks(doc.read_text(encoding="utf-8"), contents)
        write_text_atomic(doc, text)
        messages.append(f"{doc}: refreshed {', '.join(done) or 'no block'}")
    return messages + (copy_figures(results, figures) if figures else [])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, required=True,
                        help="the run's results/ folder")
    parser.add_argument("--wall", help='wall time of the run, e.g. "24 min 10 s"')
    parser.add_argument("--note", help="a note on the run, e.g. a fresh clone of a commit")
    parser.add_argument("--docs", type=Path, nargs="+",
                        default=[PROJECT / doc for doc in DOCS],
                        help="the files to refresh (default: " + " ".join(DOCS) + ")")
    parser.add_argument("--figures", type=Path, default=PROJECT / "docs" / "figures",
                        help="where the docs' figures are copied (default: docs/figures)")
    args = parser.parse_args(argv)
    try:
        for message in refresh(args.docs, args.results, args.wall, args.note, args.figures):
            print(message)
    except RefreshError as exc:
        print(f"refresh: {exc}; nothing written", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
