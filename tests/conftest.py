from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parent.parent
REAL_DATA = PROJECT.parent / "shared" / "data" / "real"
SMALL_CONFIG = PROJECT / "tests" / "config.small.yaml"


@pytest.fixture(scope="session")
def real_root() -> Path:
    """The MOTChallenge sample sequences of ../shared/data/real (absent in a user's clone)."""
    if not (REAL_DATA / "TUD-Campus" / "seqinfo.ini").is_file():
        pytest.skip(f"real MOTChallenge samples not found at {REAL_DATA}: they live in the "
                    "project's shared/ folder, which a fresh clone does not have")
    return REAL_DATA


@pytest.fixture(scope="session")
def small_synth(tmp_path_factory: pytest.TempPathFactory):
    """A small synthetic dataset (1 train + 1 test sequence), generated once per session."""
    from msdoas.synth import SynthSettings, generate_sequence, plan_sequences

    root = tmp_path_factory.mktemp("synth")
    settings = SynthSettings(train_sequences=1, test_sequences=1, frames=(60, 60),
                             people=(10, 10), image_size=(640, 360))
    plans = plan_sequences(settings, 5)
    stats = [generate_sequence(p, settings, 5, root, progress=False) for p in plans]
    return root, settings, plans, stats


def run_snakemake(workdir: Path, *args: str, check: bool = True,
                  env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``snakemake -s <project>/Snakefile --directory workdir --cores 2 ...``."""
    command = [sys.executable, "-m", "snakemake", "-s", str(PROJECT / "Snakefile"),
               "--directory", str(workdir), "--cores", "2", *args]
    result = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env)
    if check and result.returncode != 0:
        raise AssertionError(f"snakemake failed:\n{result.stdout[-3000:]}\n"
                             f"{result.stderr[-3000:]}")
    return result


@pytest.fixture(scope="session")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete run of tests/config.small.yaml (the whole pipeline, tiny), done once."""
    workdir = tmp_path_factory.mktemp("small-run")
    run_snakemake(workdir, "all", "--configfile", str(SMALL_CONFIG))
    return workdir
