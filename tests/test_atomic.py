"""Atomic writes (msdoas.atomic): the target appears, or is replaced, only once complete; an
exception or a crash leaves the old artifact or none, never half of one."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from msdoas.atomic import atomic_dir, atomic_path, write_bytes_atomic, write_text_atomic

PROJECT = Path(__file__).resolve().parent.parent


class Boom(Exception):
    pass


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def umask_027():
    """A umask other than the usual 022, so the permissions checks mean something."""
    old = os.umask(0o027)
    yield 0o027
    os.umask(old)


def test_atomic_path_replaces_the_target_only_when_the_block_completes(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with atomic_path(target) as tmp:
        assert tmp != target and tmp.parent == target.parent  # same folder: os.replace works
        tmp.write_text("new, half")
        assert target.read_text() == "old"  # readers still see the complete old file
        tmp.write_text("new, complete")
        assert target.read_text() == "old"
    assert target.read_text() == "new, complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]  # no temporary left


def test_atomic_path_leaves_no_file_when_the_block_raises(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(Boom):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise Boom
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_keeps_the_old_file_when_the_block_raises(tmp_path):
    target = tmp_path / "out.txt"
    target.write_bytes(b"old complete artifact")
    with pytest.raises(Boom):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"new but unfinish")
            raise Boom
    assert target.read_bytes() == b"old complete artifact"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_atomic_path_temporaries_are_hidden_and_distinct(tmp_path):
    """The temporary is a dot file next to the target (a crash leaves only hidden files,
    which tests/test_reliability.py relies on), and two writers never share one."""
    target = tmp_path / "model.pt"
    with atomic_path(target) as first, atomic_path(target) as second:
        assert first != second
        for tmp in (first, second):
            assert tmp.name.startswith(".model.pt.") and tmp.parent == tmp_path
            assert tmp.exists()  # reserved (mkstemp), so no other writer can take the name
        first.write_text("first")
        second.write_text("second")
    assert target.read_text() == "first"  # the outer block finished last
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_atomic_path_makes_missing_folders_and_gives_umask_permissions(tmp_path, umask_027):
    target = tmp_path / "a" / "b" / "out.txt"
    with atomic_path(target) as tmp:
        tmp.write_text("x")
    assert target.read_text() == "x"
    assert _mode(target) == 0o666 & ~umask_027  # 0640, not mkstemp's 0600


def test_text_and_bytes_helpers(tmp_path):
    text = tmp_path / "t.txt"
    write_text_atomic(text, "größe, ÷ ✓\n")
    assert text.read_bytes() == "größe, ÷ ✓\n".encode("utf-8")  # UTF-8 whatever the locale
    write_text_atomic(str(text), "again")  # a str path works too
    assert text.read_text() == "again"
    data = tmp_path / "b.bin"
    write_bytes_atomic(data, bytes(range(256)))
    assert data.read_bytes() == bytes(range(256))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.bin", "t.txt"]


def test_a_killed_writer_leaves_the_old_file_and_only_a_hidden_temporary(tmp_path):
    """A crash (os._exit: no finally, no cleanup) mid-write: the old file stays whole."""
    target = tmp_path / "out.txt"
    target.write_text("old")
    script = ("import os, sys\nfrom msdoas.atomic import atomic_path\n"
              "with atomic_path(sys.argv[1]) as tmp:\n"
              "    tmp.write_text('half')\n"
              "    os._exit(3)\n")
    done = subprocess.run([sys.executable, "-c", script, str(target)], cwd=PROJECT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 3, done.stderr
    assert target.read_text() == "old"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "out.txt"]
    assert len(leftovers) == 1 and leftovers[0].startswith(".out.txt.")


def test_atomic_dir_replaces_an_older_folder_whole(tmp_path, umask_027):
    target = tmp_path / "frames"
    target.mkdir()
    (target / "stale.png").write_text("old")
    with atomic_dir(target) as staging:
        assert staging.is_dir() and list(staging.iterdir()) == []
        assert staging.parent == tmp_path and staging.name.startswith(".frames.")
        (staging / "1.png").write_text("one")
        (staging / "2.png").write_text("two")
        assert sorted(p.name for p in target.iterdir()) == ["stale.png"]  # not yet replaced
    assert sorted(p.name for p in target.iterdir()) == ["1.png", "2.png"]  # stale one gone
    assert _mode(target) == 0o777 & ~umask_027  # 0750, not mkdtemp's 0700
    assert [p.name for p in tmp_path.iterdir()] == ["frames"]


def test_atomic_dir_keeps_the_old_folder_when_the_block_raises(tmp_path):
    target = tmp_path / "nested" / "frames"
    with pytest.raises(Boom):
        with atomic_dir(target) as staging:
            (staging / "1.png").write_text("one")
            raise Boom
    assert list(target.parent.iterdir()) == []  # nothing, not a half folder
    target.mkdir()
    (target / "kept.png").write_text("old")
    with pytest.raises(Boom):
        with atomic_dir(target) as staging:
            (staging / "sub").mkdir()
            (staging / "sub" / "1.png").write_text("one")
            raise Boom
    assert [p.name for p in target.iterdir()] == ["kept.png"]
    assert [p.name for p in target.parent.iterdir()] == ["frames"]
