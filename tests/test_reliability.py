"""Interruption, reproducibility and atomic writes, on the small test config.

A second run of tests/config.small.yaml is killed (SIGKILL, the whole process group: a
crash, not a polite stop) while the embedding trains, then resumed; everything it ends with
must equal, byte for byte, what an uninterrupted run produced.
"""

from __future__ import annotations

import ast
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch

from conftest import PROJECT, SMALL_CONFIG, run_snakemake

#: Artifacts compared by content hash. Left out: logs and benchmark records (times),
#: training histories' ``seconds`` column (compared without it below), and the figures
#: (PNG/MP4 encoders may stamp metadata).
COMPARED_SUFFIXES = {".parquet", ".txt", ".csv", ".md", ".ini"}
SKIPPED_PARTS = {"logs", "benchmarks", "figures", "preview"}
TIMED_TABLES = {"training.csv", "benchmarks.csv", "benchmarks.md"}


def content_hashes(results: Path) -> dict[str, str]:
    hashes = {}
    for path in sorted(results.rglob("*")):
        relative = path.relative_to(results)
        if not path.is_file() or SKIPPED_PARTS & set(relative.parts):
            continue
        if path.suffix == ".pt":
            state = torch.load(path, map_location="cpu", weights_only=True)
            digest = hashlib.sha256(repr(sorted(state.get("arch", {}).items())).encode())
            for name, tensor in sorted(state["state_dict"].items()):
                digest.update(name.encode())
                digest.update(tensor.numpy().tobytes())
            hashes[str(relative)] = digest.hexdigest()
        elif path.suffix in COMPARED_SUFFIXES and path.name not in TIMED_TABLES:
            if path.parent.name == "heads" and path.suffix == ".csv":  # per-epoch seconds
                table = pd.read_csv(path).drop(columns=["seconds"])
                hashes[str(relative)] = hashlib.sha256(table.to_csv().encode()).hexdigest()
            else:
                hashes[str(relative)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return hashes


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
    # Resume: Snakemake sees the unfinished job and reruns it; nothing else is needed.
    resumed = run_snakemake(tmp_path, "all", *config, "--rerun-incomplete")
    assert "train_embedding" in resumed.stdout + resumed.stderr
    first, second = content_hashes(small_run / "results"), content_hashes(tmp_path / "results")
    assert len(first) > 60
    assert sorted(first) == sorted(second)
    different = [name for name in first if first[name] != second[name]]
    assert not different, f"artifacts differ between two runs of one config: {different}"


WRITERS = {"to_csv", "to_parquet", "write_table", "save", "write_text", "write_bytes",
           "imwrite", "savefig"}


def test_every_artifact_write_goes_through_an_atomic_temporary_file():
    """No module writes a final path directly: each writer call targets the temporary path
    that ``msdoas.atomic.atomic_path`` yields (named ``tmp``), or an atomic helper."""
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
            target_is_tmp = any("tmp" in n or "staging" in n for n in names)
            writes_to_self = node.func.attr in {"write_text", "write_bytes"} and any(
                "tmp" in n or "staging" in n for n in {x.id for x in ast.walk(node.func.value)
                                                       if isinstance(x, ast.Name)})
            if not (target_is_tmp or writes_to_self):
                offenders.append(f"{path.relative_to(PROJECT)}:{node.lineno} {node.func.attr}")
    assert not offenders, "writes that bypass msdoas.atomic:\n" + "\n".join(offenders)
