"""``python -m msdoas``: every command parses, and stages run end to end from ``--settings``
JSON or from the config, with plain errors (no traceback) for bad settings."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from msdoas.cli import _commands, build_parser
from msdoas.config import DEFAULT_CONFIG, load_config
from msdoas.crops import extract_crops, read_crop_meta, read_crop_pixels, select_rows
from msdoas.mot.sequences import Sequence, load_sequence

COMMANDS = [command.name for command in _commands()]


def _run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "msdoas", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def test_the_command_table_names_each_command_once():
    assert len(COMMANDS) == len(set(COMMANDS)) and len(COMMANDS) >= 20
    assert {"crops", "split", "train-embedding", "embed", "tracklets", "train-head",
            "evaluate", "tables", "embed-detections", "track", "mot-metrics",
            "benchmark-table", "validate-config"} <= set(COMMANDS)
    parser = build_parser()
    for command in _commands():
        assert command.help and callable(command.run)
    args = parser.parse_args(["track", "--sequence-dir", "s", "--out", "o"])
    assert args.variant == "msdoas" and args.settings is None and args.config is None


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_every_command(command):
    done = _run(command, "--help")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: python -m msdoas {command} "), done.stdout[:200]


@pytest.mark.parametrize("args, flag", [
    (["crops", "--sequence-dir", "s", "--out", "o", "--classes", "1"], "--classes"),
    (["crops", "--sequence-dir", "s", "--out", "o", "--min-visibility", "0.3"],
     "--min-visibility"),
    (["split", "--crops", "c", "--folders", "train", "--out", "o", "--val-fraction", "0.1"],
     "--val-fraction"),
    (["train-head", "--train", "t", "--val", "v", "--features", "f", "--out-model", "m",
      "--out-history", "h", "--contrast", "concat"], "--contrast"),
    (["track", "--sequence-dir", "s", "--out", "o", "--memory", "5"], "--memory"),
])
def test_settings_flags_are_gone(args, flag):
    """Settings come as --settings JSON (or from --config), not one flag each."""
    done = _run(*args)
    assert done.returncode == 2 and f"unrecognized arguments: {flag}" in done.stderr


def test_frames_options_remain():
    parser = build_parser()
    assert parser.parse_args(["preview", "--sequence-dir", "s", "--out", "o",
                              "--frames", "3"]).frames == 3
    assert parser.parse_args(["overlay", "--sequence-dir", "s", "--results", "r", "--out",
                              "o", "--frames", "7"]).frames == 7


def test_validate_config(tmp_path):
    done = _run("validate-config", "--config", str(DEFAULT_CONFIG))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{DEFAULT_CONFIG}: valid"
    done = _run("validate-config", cwd=tmp_path)  # default: the project's config.yaml
    assert done.returncode == 0 and done.stdout.strip() == "config.yaml: valid"
    bad = tmp_path / "bad.yaml"
    bad.write_text(DEFAULT_CONFIG.read_text().replace("seed: 17", "seed: 17\nsed: 3"))
    done = _run("validate-config", "--config", str(bad))
    assert done.returncode == 2
    assert "config key 'sed' is unknown" in done.stderr and "Traceback" not in done.stderr


@pytest.fixture(scope="module")
def sequence_dir(small_synth) -> Path:
    root, _, plans, _ = small_synth
    return root / "train" / f"{plans[0].name}-FRCNN"


def _check_crops(path: Path, seq: Sequence, classes: list[int], min_visibility: float
                 ) -> int:
    """The file holds the crops the library cuts with these settings (the kept gt rows,
    less boxes under 2 pixels inside the image), pixels included."""
    schema = pq.read_schema(path)
    assert schema.names == ["seq", "frame", "id", "x", "y", "w", "h", "visibility", "pixels"]
    meta = read_crop_meta(path)
    want_meta, want_pixels = extract_crops(seq, classes, min_visibility, progress=False)
    pd.testing.assert_frame_equal(meta, want_meta)
    np.testing.assert_array_equal(read_crop_pixels(path), want_pixels)
    kept = select_rows(seq.read_gt(), classes, min_visibility)
    assert 0 < len(meta) <= len(kept) and len(meta) >= 0.95 * len(kept)
    assert (meta["visibility"] >= min_visibility).all() and set(meta["seq"]) == {seq.base}
    return len(meta)


def test_crops_from_settings_json_and_from_the_config(sequence_dir, tmp_path):
    seq = load_sequence(sequence_dir)
    given = tmp_path / "given.parquet"
    done = _run("crops", "--quiet", "--sequence-dir", str(sequence_dir), "--out", str(given),
                "--settings", '{"classes": [1], "min_visibility": 0.0}')
    assert done.returncode == 0, done.stderr
    everyone = _check_crops(given, seq, [1], 0.0)
    # Without --settings: the project config's crops section.
    section = load_config()["crops"]
    configured = tmp_path / "configured.parquet"
    done = _run("crops", "--quiet", "--sequence-dir", str(sequence_dir), "--out",
                str(configured))
    assert done.returncode == 0, done.stderr
    visible = _check_crops(configured, seq, section["classes"], section["min_visibility"])
    assert section["min_visibility"] > 0 and visible < everyone
    # A by-hand --settings may leave keys out: they take the defaults (config.yaml's).
    partial = tmp_path / "partial.parquet"
    done = _run("crops", "--quiet", "--sequence-dir", str(sequence_dir), "--out",
                str(partial), "--settings", '{"classes": [1]}')
    assert done.returncode == 0, done.stderr
    assert partial.read_bytes() == configured.read_bytes()
    # And --config picks another config file.
    config = tmp_path / "other.yaml"
    config.write_text(DEFAULT_CONFIG.read_text().replace("min_visibility: 0.3",
                                                         "min_visibility: 0.0"))
    other = tmp_path / "other.parquet"
    done = _run("crops", "--quiet", "--sequence-dir", str(sequence_dir), "--out", str(other),
                "--config", str(config))
    assert done.returncode == 0, done.stderr
    assert _check_crops(other, seq, [1], 0.0) == everyone


@pytest.mark.parametrize("command, settings, unknown", [
    ("crops", '{"classes": [1], "min_visibilty": 0.3}', "min_visibilty"),
    ("track", '{"detector_scores": {"default": [0.1, 0.5]}, "min_hits": 1}',
     "detector_scores"),
])
def test_a_bad_settings_key_fails_plainly(sequence_dir, tmp_path, command, settings, unknown):
    out = tmp_path / "out"
    done = _run(command, "--quiet", "--sequence-dir", str(sequence_dir), "--out", str(out),
                "--settings", settings)
    assert done.returncode == 2
    assert f"unknown settings ['{unknown}']" in done.stderr and "Allowed:" in done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists()


def test_settings_that_are_not_json_fail_plainly(sequence_dir, tmp_path):
    done = _run("crops", "--sequence-dir", str(sequence_dir), "--out",
                str(tmp_path / "c.parquet"), "--settings", "{classes: [1]}")
    assert done.returncode == 2 and "--settings is not valid JSON" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("given, run, expected_offset", [(None, 0, 0), (None, 2, 2000),
                                                         ("5", 2, None)])
def test_train_head_by_hand_takes_the_configs_head_seed(monkeypatch, tmp_path, given, run,
                                                        expected_offset):
    """Without --seed, a head trained by hand gets the seed its rule would pass
    (head_seed: seed + i + 1000 * head.seed); --seed, where given, wins."""
    import yaml

    import msdoas.head.training
    from msdoas.cli import main
    config = load_config()
    config["head"]["seed"] = run
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    seen = {}
    monkeypatch.setattr(msdoas.head.training, "fit_head", lambda *a: seen.setdefault("seed", a[6]))
    args = ["train-head", "--train", str(tmp_path / "TR4.parquet"), "--val", "VAL4.parquet",
            "--features", "f.parquet", "--out-model", "m.pt", "--out-history", "h.csv",
            "--config", str(path)]
    assert main(args + (["--seed", given] if given else [])) == 0
    want = int(given) if given else config["seed"] + 4 + expected_offset
    assert seen["seed"] == want


class _FakeLibc:
    def __init__(self, accepts: bool = True) -> None:
        self.calls: list[tuple[int, int]] = []
        self.accepts = accepts

    def mallopt(self, parameter: int, value: int) -> int:
        self.calls.append((parameter, value))
        return 1 if self.accepts else 0


def test_jobs_keep_freed_memory_unless_the_user_chose(monkeypatch):
    from msdoas import cli
    for variable in (cli.MALLOC_VARIABLE, *cli._GLIBC_MALLOC_VARIABLES):
        monkeypatch.delenv(variable, raising=False)
    fake = _FakeLibc()
    monkeypatch.setattr(cli.ctypes, "CDLL", lambda name: fake)
    assert cli.keep_freed_memory()
    assert fake.calls == list(cli.MALLOC_PARAMETERS.items())
    # A C library that refuses a parameter: reported, nothing else fails.
    monkeypatch.setattr(cli.ctypes, "CDLL", lambda name: _FakeLibc(accepts=False))
    assert not cli.keep_freed_memory()
    # The user's own choice is left alone: MSDOAS_MALLOC=default, or glibc's variables.
    fake = _FakeLibc()
    monkeypatch.setattr(cli.ctypes, "CDLL", lambda name: fake)
    monkeypatch.setenv(cli.MALLOC_VARIABLE, "default")
    assert not cli.keep_freed_memory()
    monkeypatch.delenv(cli.MALLOC_VARIABLE)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "0")
    assert not cli.keep_freed_memory()
    assert fake.calls == []
    # No mallopt (another C library): nothing happens.
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_")
    monkeypatch.setattr(cli.ctypes, "CDLL", lambda name: object())
    assert not cli.keep_freed_memory()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_keep_freed_memory_takes_on_glibc():
    code = ("import os\n"
            "for v in ('MSDOAS_MALLOC', 'MALLOC_MMAP_THRESHOLD_', 'MALLOC_TRIM_THRESHOLD_',"
            " 'MALLOC_TOP_PAD_'):\n    os.environ.pop(v, None)\n"
            "from msdoas.cli import keep_freed_memory; print(keep_freed_memory())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    expected = "True" if platform.libc_ver()[0] == "glibc" else "False"
    assert out.stdout.strip() == expected
