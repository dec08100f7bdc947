"""A MOTChallenge submission: the tracker results of a benchmark packed into one zip."""

from __future__ import annotations

import zipfile
from pathlib import Path

from msdoas.atomic import atomic_path
from msdoas.errors import MotFormatError
from msdoas.mot.formats import read_results


def pack_submission(result_paths: list[Path], out: Path) -> Path:
    """A MOTChallenge submission: every results file at the zip's root under its sequence
    folder's name with the detector suffix (``MOT17-01-DPM.txt``), as the server expects."""
    names = [Path(p).name for p in result_paths]
    if len(set(names)) != len(names):
        raise MotFormatError(Path(out), None, "two results files share a name",
                             "give each sequence folder once")
    with atomic_path(out) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(result_paths, key=lambda p: Path(p).name):
                read_results(path)  # a malformed file stops here, naming its line
                archive.write(path, arcname=Path(path).name)
    return Path(out)
