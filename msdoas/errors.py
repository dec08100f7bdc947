"""Error types a user can act on: each names the file, the line and the fix."""

from __future__ import annotations

from pathlib import Path


class MsdoasError(Exception):
    """Base class of every error the pipeline raises on purpose."""


class MotFormatError(MsdoasError, ValueError):
    """A MOTChallenge file (gt, det, results, seqinfo, images) is malformed or incomplete."""

    def __init__(self, path: str | Path, line: int | None, problem: str, fix: str) -> None:
        self.path = Path(path)
        self.line = line
        self.problem = problem
        self.fix = fix
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {problem}. Fix: {fix}")


class ConfigError(MsdoasError, ValueError):
    """The configuration has an unknown key, a wrong type or a value out of range."""
