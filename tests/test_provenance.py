"""Code versions of the rules: what makes incremental rebuilds trustworthy."""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest

from msdoas.provenance import PACKAGE_DIR, code_version, stage_modules


@pytest.fixture()
def package_copy(tmp_path) -> Path:
    target = tmp_path / "msdoas"
    shutil.copytree(PACKAGE_DIR, target, ignore=shutil.ignore_patterns("__pycache__"))
    return target


def test_stage_modules_follow_imports_and_leave_unused_modules_out():
    track = stage_modules("track")
    # cli -> tracking.run -> tracking.tracker -> tracking.matching, boxes; -> appearance ->
    # doas; the package __init__ files come along.
    assert {"msdoas.tracking", "msdoas.tracking.run", "msdoas.tracking.tracker",
            "msdoas.tracking.matching", "msdoas.tracking.appearance", "msdoas.boxes",
            "msdoas.mot", "msdoas.mot.formats", "msdoas.mot.sequences", "msdoas.doas"} <= set(track)
    assert "msdoas.synth" not in track and "msdoas.plots" not in track
    assert "msdoas.mot.submission" not in track  # msdoas/mot/__init__.py re-exports nothing
    # the tracker's IoU lives in msdoas.boxes
    assert not any(m.startswith("msdoas.metrics") for m in track)
    assert {"msdoas.metrics.scoring", "msdoas.metrics.preprocessing", "msdoas.metrics.export",
            "msdoas.boxes"} <= set(stage_modules("mot-metrics"))
    # The exports write tables and files; they compute no score.
    for command in ("mot-comparison", "trackeval-export"):
        exported = set(stage_modules(command))
        assert "msdoas.metrics.export" in exported, command
        assert not {"msdoas.metrics.scoring", "msdoas.metrics.preprocessing"} & exported
    synth = stage_modules("synth")
    assert {"msdoas.synth", "msdoas.synth.render", "msdoas.synth.world"} <= set(synth)
    # The config's schema reads the variants' declaration (plain data, and the package's
    # docstring-only __init__), never the tracker itself.
    tracking = {m for m in synth if m.startswith("msdoas.tracking")}
    assert tracking == {"msdoas.tracking", "msdoas.tracking.variants"}, tracking
    init = (PACKAGE_DIR / "tracking" / "__init__.py").read_text()
    assert not any(isinstance(node, (ast.Import, ast.ImportFrom))
                   for node in ast.walk(ast.parse(init)))
    with pytest.raises(KeyError, match="no command 'nonsense'"):
        code_version("nonsense")


def _within(command: str, package: str) -> set[str]:
    """The modules of ``package`` (itself included) that ``command``'s code version hashes."""
    return {m for m in stage_modules(command) if m == package or m.startswith(package + ".")}


def test_an_edit_of_the_head_does_not_rerun_the_embedding_or_the_previews():
    # The ROC maths the embedding uses for model selection lives apart from the 5x5
    # evaluation (which scores heads), so the head's code is not the embedding's.
    for command in ("train-embedding", "embed", "embed-detections", "preview", "overlay",
                    "crops", "tracklets"):
        assert not _within(command, "msdoas.head"), command
    for command in ("train-head", "evaluate", "track"):
        assert {"msdoas.head", "msdoas.head.model", "msdoas.head.inputs"} <= _within(
            command, "msdoas.head"), command


def test_an_edit_of_the_training_code_does_not_rerun_feature_extraction_or_tracking():
    # The packages' __init__ re-export nothing, so a stage hashes only the submodules it
    # imports: extracting features and tracking use a trained model, not its training.
    assert _within("train-embedding", "msdoas.embedding") == {
        "msdoas.embedding", "msdoas.embedding.net", "msdoas.embedding.training",
        "msdoas.embedding.inference"}
    for command in ("embed", "embed-detections", "track"):
        assert _within(command, "msdoas.embedding") == {
            "msdoas.embedding", "msdoas.embedding.net", "msdoas.embedding.inference"}, command
    assert "msdoas.head.training" in _within("train-head", "msdoas.head")
    assert "msdoas.head.training" not in _within("track", "msdoas.head")
    for package in ("embedding", "head"):  # a docstring, no imports to re-export
        body = ast.parse((PACKAGE_DIR / package / "__init__.py").read_text()).body
        assert len(body) == 1 and isinstance(body[0], ast.Expr), package


def test_code_version_changes_with_code_not_with_comments(package_copy):
    before = {c: code_version(c, package_copy) for c in ("track", "synth", "tables")}
    assert before == {c: code_version(c) for c in before}  # a copy hashes the same
    tracker = package_copy / "tracking" / "tracker.py"
    tracker.write_text(tracker.read_text() + "\n# only a comment\n")
    assert code_version("track", package_copy) == before["track"]
    tracker.write_text(tracker.read_text() + "\nEDITED = 1\n")
    assert code_version("track", package_copy) != before["track"]
    assert code_version("synth", package_copy) == before["synth"]
    # An edit of the command's own CLI function counts too.
    cli = package_copy / "cli.py"
    cli.write_text(cli.read_text().replace("def cmd_tables(args: argparse.Namespace) -> None:\n",
                                           "def cmd_tables(args: argparse.Namespace) -> None:\n"
                                           "    print('edited')\n"))
    assert code_version("tables", package_copy) != before["tables"]


def test_every_command_has_a_code_version():
    from msdoas.cli import _commands
    versions = {c.name: code_version(c.name) for c in _commands()}
    assert all(len(v) == 12 and int(v, 16) >= 0 for v in versions.values())
