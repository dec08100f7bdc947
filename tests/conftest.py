from __future__ import annotations

import hashlib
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
    settings = SynthSettings(train_sequences=1, test_sequences=1, val_sequences=0,
                             frames=(60, 60),
                             people=(10, 10), image_size=(640, 360))
    plans = plan_sequences(settings, 5)
    stats = [generate_sequence(p, settings, 5, root, progress=False) for p in plans]
    return root, settings, plans, stats


@pytest.fixture(scope="session")
def tiny_sets(small_synth):
    """Train/val crop sets of the small dataset for the embedding tests (embedding_data)."""
    from embedding_data import tiny_crop_sets
    return tiny_crop_sets(small_synth)


@pytest.fixture(scope="session")
def tiny_model(tiny_sets):
    """The tiny embedding net briefly trained, (model, history), shared by its tests."""
    from embedding_data import train_tiny
    return train_tiny(tiny_sets)


def tiny_sequence(root: Path, name: str, frames: int, det_lines: list[str],
                  images: bool = True) -> Path:
    """A tiny MOTChallenge folder: grey 64x48 frames and the given det.txt lines."""
    import cv2
    import numpy as np

    from msdoas.mot.formats import SeqInfo, write_seqinfo
    folder = root / name
    (folder / "det").mkdir(parents=True)
    (folder / "img1").mkdir()
    write_seqinfo(folder / "seqinfo.ini", SeqInfo(name, "img1", 25, frames, 64, 48, ".jpg"))
    (folder / "det" / "det.txt").write_text("".join(line + "\n" for line in det_lines))
    for frame in range(1, frames + 1 if images else 1):
        cv2.imwrite(str(folder / "img1" / f"{frame:06d}.jpg"),
                    np.full((48, 64, 3), 40 * frame % 255, np.uint8))
    return folder


def run_snakemake(workdir: Path, *args: str, check: bool = True,
                  env: dict[str, str] | None = None,
                  snakefile: Path = PROJECT / "Snakefile") -> subprocess.CompletedProcess:
    """``snakemake -s <project>/Snakefile --directory workdir --cores 2 ...``."""
    command = [sys.executable, "-m", "snakemake", "-s", str(snakefile),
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
            import torch
            state = torch.load(path, map_location="cpu", weights_only=True)
            digest = hashlib.sha256(repr(sorted(state.get("arch", {}).items())).encode())
            for name, tensor in sorted(state["state_dict"].items()):
                digest.update(name.encode())
                digest.update(tensor.numpy().tobytes())
            hashes[str(relative)] = digest.hexdigest()
        elif path.suffix in COMPARED_SUFFIXES and path.name not in TIMED_TABLES:
            if path.parent.name == "heads" and path.suffix == ".csv":  # per-epoch seconds
                import pandas as pd
                table = pd.read_csv(path).drop(columns=["seconds"])
                hashes[str(relative)] = hashlib.sha256(table.to_csv().encode()).hexdigest()
            else:
                hashes[str(relative)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return hashes


@pytest.fixture(autouse=True)
def _restore_float_mode():
    """Stages that score with torch set flush-to-zero for the whole process
    (modelio.fast_float_mode, right for a pipeline job); a test must not leave it on for the
    next one (hypothesis refuses to draw floats under it)."""
    yield
    if "torch" in sys.modules:
        sys.modules["torch"].set_flush_denormal(False)


@pytest.fixture(scope="session")
def tud_campus() -> tuple[Path, Path]:
    """motmetrics' TUD-Campus gt.txt and the tracker output (test.txt) it publishes scores
    of: a real sequence every install has."""
    import motmetrics
    data = Path(motmetrics.__file__).parent / "data" / "TUD-Campus"
    return data / "gt.txt", data / "test.txt"


@pytest.fixture
def lstm_batches(monkeypatch) -> list[int]:
    """The batch sizes (padded) of every tracking-time LSTM call, as they happen."""
    from msdoas.tracking.head_inference import HeadInference
    batches: list[int] = []
    encode = HeadInference.encode

    def counted(self, histories):
        batches.append(-(-len(histories) // 8) * 8)
        return encode(self, histories)

    monkeypatch.setattr("msdoas.tracking.head_inference.HeadInference.encode", counted)
    return batches
