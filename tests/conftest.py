from __future__ import annotations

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
