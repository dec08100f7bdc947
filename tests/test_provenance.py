"""Code versions of the rules: what makes incremental rebuilds trustworthy."""

from __future__ import annotations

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
            "msdoas.mot", "msdoas.doas"} <= set(track)
    assert "msdoas.synth" not in track and "msdoas.plots" not in track
    assert "msdoas.metrics" not in track  # the tracker's IoU lives in msdoas.boxes
    assert {"msdoas.metrics", "msdoas.boxes"} <= set(stage_modules("mot-metrics"))
    synth = stage_modules("synth")
    assert {"msdoas.synth", "msdoas.synth.render", "msdoas.synth.world"} <= set(synth)
    assert "msdoas.tracking.tracker" not in synth and "msdoas.tracking" not in synth
    with pytest.raises(KeyError, match="no command 'nonsense'"):
        code_version("nonsense")


def test_an_edit_of_the_head_does_not_rerun_the_embedding_or_the_previews():
    # The ROC maths the embedding uses for model selection lives apart from the 5x5
    # evaluation (which scores heads), so the head's code is not the embedding's.
    for command in ("train-embedding", "embed", "embed-detections", "preview", "overlay",
                    "crops", "tracklets"):
        assert "msdoas.head" not in stage_modules(command), command
    for command in ("train-head", "evaluate", "track"):
        assert "msdoas.head" in stage_modules(command), command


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
