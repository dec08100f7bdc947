"""The docs: docs/refresh.py replaces only its generated blocks, and README.md stays a user
guide (short, its sections in the agreed order, the test command that .ci/run runs)."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parent.parent
SCRIPT = PROJECT / "docs" / "refresh.py"
README = PROJECT / "README.md"
# The README's sections, in this order (a heading may say more after these words).
SECTIONS = ["Quick start", "What you get", "Using a real MOTChallenge folder",
            "Configuration", "Layout", "Running on a cluster", "How it is tested"]


def load_refresh():
    spec = importlib.util.spec_from_file_location("refresh", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def block(name: str, body: str) -> str:
    return f"<!-- BEGIN generated:{name} -->\n{body}<!-- END generated:{name} -->\n"


TINY = ("# Results\n\nProse before the run.\n\n" + block("run", "old run\n")
        + "\nHeads, as measured:\n\n" + block("accuracy", "OLD ACCURACY\n")
        + "\nProse between.\n\n" + block("mot_msdoas", "OLD MSDOAS\n")
        + block("tracklets", "OLD TRACKLETS\n")
        + "\n" + block("peers", "OLD PEERS\n") + "\nProse after.\n")


def fake_results(root: Path) -> Path:
    """A small results/ with what the tiny doc and the README summaries read; no peers."""
    tables = root / "tables"
    tables.mkdir(parents=True)
    (tables / "accuracy.md").write_text("# Maximum accuracy [%]\n\n| model | TS1 |\n"
                                        "|---|---|\n| TR4 | 99.55 |\n")
    (tables / "mot_msdoas.md").write_text("# Tracker msdoas\n\n| sequence | HOTA |\n"
                                          "|---|---|\n| **OVERALL** | 57.4% |\n")
    (tables / "accuracy.csv").write_text(
        "model,TS1,TS1_th,TS1_grid,TS2,TS2_th,TS2_grid\n"
        "TR1,99.59,0.5,99.5,96.39,0.5,96.3\nTR4,99.55,0.5,99.5,96.31,0.5,96.2\n"
        "TR5,99.49,0.5,99.4,96.43,0.5,96.4\n"
        '"SS-DoAS (single-shot, Euclidean)",99.43,0.4,99.4,95.50,0.4,95.5\n')
    (tables / "mot_comparison.csv").write_text(
        "tracker,MOTA,IDsw,IDF1,HOTA\nmsdoas,0.650,578,0.734,0.574\n"
        "msdoas-interpolated,0.652,543,0.738,0.579\n")
    (root / "tracklets").mkdir()
    (root / "tracklets" / "summary.csv").write_text("set,tracklets\nTR1,20000\n")
    return root


def run_refresh(results: Path, *docs: Path, extra: tuple[str, ...] = ()
                ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--results", str(results),
                           "--docs", *map(str, docs), *extra],
                          capture_output=True, text=True, cwd=PROJECT)


def test_refresh_replaces_only_the_blocks_and_keeps_the_prose(tmp_path):
    results = fake_results(tmp_path / "results")
    doc = tmp_path / "doc.md"
    doc.write_text(TINY)
    done = run_refresh(results, doc, extra=("--wall", "24 min 10 s", "--note", "a test",
                                            "--figures", str(tmp_path / "figures")))
    assert done.returncode == 0, done.stderr
    text = doc.read_text()
    for prose in ("# Results\n\nProse before the run.\n\n", "\nHeads, as measured:\n\n",
                  "\nProse between.\n\n", "\nProse after.\n"):
        assert prose in text
    assert "OLD ACCURACY" not in text and "| TR4 | 99.55 |" in text
    assert "*Maximum accuracy [%]* (`results/tables/accuracy.md`)" in text
    assert "OLD MSDOAS" not in text and "| **OVERALL** | 57.4% |" in text
    assert "OLD TRACKLETS" not in text and "| TR1 | 20000 |" in text
    run = text.split("<!-- BEGIN generated:run -->\n")[1].split("<!-- END")[0]
    assert "old run" not in run
    for item in ("- date: ", "- commit: ", "- CPU: ", "- numeric mode of the learning "
                 "stages: ", "- wall time: 24 min 10 s", "- note: a test"):
        assert item in run
    assert ("bf16 autocast" in run) != ("fp32" in run)
    assert text.count("<!-- BEGIN generated:") == text.count("<!-- END generated:") == 5
    assert not list(tmp_path.glob(".doc.md.*"))  # the temporary file was renamed


def test_a_missing_optional_file_leaves_its_block_and_says_so(tmp_path):
    results = fake_results(tmp_path / "results")
    doc = tmp_path / "doc.md"
    doc.write_text(TINY)
    done = run_refresh(results, doc)
    assert done.returncode == 0, done.stderr
    assert block("peers", "OLD PEERS\n") in doc.read_text()
    assert re.search(r"peers: .*bench/peers\.md not found \(optional\)", done.stdout)


def test_the_docs_figures_are_copied_from_the_run(tmp_path):
    results = fake_results(tmp_path / "results")
    (results / "tuning").mkdir()
    (results / "tuning" / "transfer.png").write_bytes(b"\x89PNG transfer")
    doc = tmp_path / "doc.md"
    doc.write_text(TINY)
    figures = tmp_path / "figures"
    done = run_refresh(results, doc, extra=("--figures", str(figures)))
    assert done.returncode == 0, done.stderr
    assert (figures / "transfer.png").read_bytes() == b"\x89PNG transfer"
    assert not (figures / "realism.png").exists()  # not in this run: nothing copied


def test_a_missing_required_file_writes_nothing(tmp_path):
    results = fake_results(tmp_path / "results")
    (results / "tables" / "mot_msdoas.md").unlink()
    doc = tmp_path / "doc.md"
    doc.write_text(TINY)
    done = run_refresh(results, doc)
    assert done.returncode == 1
    assert "mot_msdoas.md" in done.stderr
    assert doc.read_text() == TINY


def test_the_readme_summaries_come_from_the_csv_tables(tmp_path):
    refresh = load_refresh()
    results = fake_results(tmp_path / "results")
    heads = refresh.heads_summary(results / "tables" / "accuracy.csv")
    assert heads.splitlines()[0] == "| head | TS1 | TS2 |"
    assert "| TR4 | 99.55 | 96.31 |" in heads and "TR1" not in heads
    assert "| SS-DoAS (single-shot) | 99.43 | 95.50 |" in heads
    tracking = refresh.tracking_summary(results / "tables" / "mot_comparison.csv")
    assert "| msdoas | 57.4 | 73.4 | 65.0 | 578 |" in tracking
    assert "| msdoas-interpolated (offline) | 57.9 | 73.8 | 65.2 | 543 |" in tracking


def test_every_doc_block_has_a_known_source():
    refresh = load_refresh()
    for doc in refresh.DOCS:
        for name in refresh.block_names(PROJECT / doc):
            assert name == "run" or refresh.source_of(name), f"{doc}: block {name}"


def test_readme_is_a_short_user_guide_in_the_agreed_order():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 400
    headings = [line[3:] for line in lines if line.startswith("## ")]
    found = [next((i for i, h in enumerate(headings) if h.startswith(s)), None)
             for s in SECTIONS]
    assert None not in found, dict(zip(SECTIONS, found))
    assert found == sorted(found), headings
    assert "```mermaid" in lines and any(line.startswith("flowchart") for line in lines)


def test_ci_runs_the_readmes_test_command():
    """.ci/run runs exactly the README's test command (its set-up, lint and tests)."""
    readme = README.read_text(encoding="utf-8")
    commands = re.findall(r"^python3 -m venv .*$", readme, re.M)
    tests = [c for c in commands if c.endswith("python -m pytest -q")]
    assert len(tests) == 1
    ci = [line for line in (PROJECT / ".ci" / "run").read_text().splitlines()
          if line.startswith("python3 -m venv ")]
    assert len(ci) == 1
    assert ci == tests, (tests[0], ci[0])
    assert ".ci/lint" in tests[0].split(" && ")


def anchors(path: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings."""
    headings = re.findall(r"^#+ (.+)$", path.read_text(encoding="utf-8"), re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("doc", ["README.md", "docs/results.md", "docs/performance.md",
                                 "docs/experiments.md", "docs/method.md"])
def test_the_docs_links_point_at_files_and_headings_that_exist(doc):
    text = (PROJECT / doc).read_text(encoding="utf-8")
    for target, anchor in re.findall(r"\]\(([^)#\s]+)(?:#([^)]*))?\)", text):
        if target.startswith(("http://", "https://")):
            continue
        path = (PROJECT / doc).parent / target
        assert path.exists(), f"{doc}: link to {target}"
        assert not anchor or anchor in anchors(path), f"{doc}: link to {target}#{anchor}"
