"""Interruption, reproducibility and atomic writes, on the small test config.

A second run of tests/config.small.yaml is killed (SIGKILL, the whole process group: a
crash, not a polite stop) while the embedding trains, then resumed; everything it ends with
must equal, byte for byte, what an uninterrupted run produced. Both runs are fp32 (the
small config turns bf16 off for the embedding, the heads and the tracker), so this is also
the check that two runs of one config and seed give identical artifacts.
"""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import PROJECT, SMALL_CONFIG, content_hashes, run_snakemake

def _training_process(workdir: Path) -> int | None:
    """PID of the embedding-training job of the run in ``workdir``, if it is running."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes().split(b"\0")
            cwd = os.readlink(entry / "cwd")
        except OSError:
            continue
        if b"train-embedding" in command and b"msdoas" in command and cwd == str(workdir):
            return int(entry.name)
    return None


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the job")
def test_a_crash_mid_training_resumes_to_the_same_artifacts(small_run, tmp_path):
    config = ["--configfile", str(SMALL_CONFIG)]
    command = [sys.executable, "-m", "snakemake", "-s", str(PROJECT / "Snakefile"),
               "--directory", str(tmp_path), "--cores", "2", "all", *config]
    run = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
    log = tmp_path / "results" / "logs" / "embedding" / "train.log"
    deadline = time.monotonic() + 600
    try:
        # Wait until the training job is inside its epoch loop, then kill everything.
        while time.monotonic() < deadline and run.poll() is None:
            if _training_process(tmp_path) and log.is_file() and "embedding epoch" in \
                    log.read_text(errors="replace"):
                break
            time.sleep(0.05)
        assert run.poll() is None, "the run ended before the training could be interrupted"
        os.killpg(run.pid, signal.SIGKILL)
        run.wait(timeout=60)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
    model = tmp_path / "results" / "embedding" / "model.pt"
    assert not model.exists(), "a killed training left a model file that looks complete"
    leftovers = [p.name for p in model.parent.glob("*")] if model.parent.exists() else []
    assert all(name.startswith(".") for name in leftovers), leftovers
    # Resume as after a crash: release the lock the killed run left, rerun what it left
    # unfinished.
    run_snakemake(tmp_path, "--unlock", *config)
    resumed = run_snakemake(tmp_path, "all", *config, "--rerun-incomplete")
    assert "train_embedding" in resumed.stdout + resumed.stderr
    import yaml
    small = yaml.safe_load(SMALL_CONFIG.read_text())
    assert [small[k]["bf16"] for k in ("embedding", "head", "tracker")] == [False] * 3
    first, second = content_hashes(small_run / "results"), content_hashes(tmp_path / "results")
    assert len(first) > 60
    assert sorted(first) == sorted(second)
    different = [name for name in first if first[name] != second[name]]
    assert not different, f"artifacts differ between two runs of one config: {different}"


WRITERS = {"to_csv", "to_parquet", "write_table", "save", "write_text", "write_bytes",
           "imwrite", "savefig"}


def test_every_artifact_write_goes_through_an_atomic_temporary_file():
    """No module writes a final path directly: each writer call targets the temporary path
    that ``msdoas.atomic.atomic_path`` yields (named ``tmp``), a staging folder renamed into
    place when complete (``staging``), or an in-memory buffer handed to an atomic helper."""
    offenders = []
    for path in sorted((PROJECT / "msdoas").rglob("*.py")):
        if path.name == "atomic.py":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in WRITERS):
                continue
            names = {n.id for arg in [*node.args, *(k.value for k in node.keywords)]
                     for n in ast.walk(arg) if isinstance(n, ast.Name)}
            target_is_tmp = any(m in n for n in names for m in ("tmp", "staging", "buffer"))
            writes_to_self = node.func.attr in {"write_text", "write_bytes"} and any(
                "tmp" in n or "staging" in n for n in {x.id for x in ast.walk(node.func.value)
                                                       if isinstance(x, ast.Name)})
            if not (target_is_tmp or writes_to_self):
                offenders.append(f"{path.relative_to(PROJECT)}:{node.lineno} {node.func.attr}")
    assert not offenders, "writes that bypass msdoas.atomic:\n" + "\n".join(offenders)
