"""Error types (msdoas.errors): MotFormatError's message names the file, the line and the
fix; every deliberate error is an MsdoasError, the input errors ValueErrors too."""

from __future__ import annotations

from pathlib import Path

import pytest

from msdoas.errors import ConfigError, MotFormatError, MsdoasError


def test_mot_format_error_names_the_file_the_line_and_the_fix():
    error = MotFormatError("data/SEQ/det/det.txt", 12, "box width w <= 0",
                           "drop the line or give it a positive width")
    assert str(error) == ("data/SEQ/det/det.txt:12: box width w <= 0. "
                          "Fix: drop the line or give it a positive width")
    assert error.path == Path("data/SEQ/det/det.txt") and isinstance(error.path, Path)
    assert (error.line, error.problem) == (12, "box width w <= 0")
    assert error.fix == "drop the line or give it a positive width"


def test_mot_format_error_without_a_line_names_only_the_file():
    error = MotFormatError(Path("SEQ/seqinfo.ini"), None, "seqLength missing", "add it")
    assert str(error) == "SEQ/seqinfo.ini: seqLength missing. Fix: add it"
    assert error.line is None


@pytest.mark.parametrize("error", [
    MotFormatError("det.txt", 1, "problem", "fix"),
    ConfigError("tracker.min_iou: 2 is above 1"),
])
def test_deliberate_errors_are_msdoas_errors_and_value_errors(error):
    """Callers catch MsdoasError (the CLI prints it without a traceback); code that
    validates input may catch ValueError."""
    assert isinstance(error, MsdoasError) and isinstance(error, ValueError)
    with pytest.raises(MsdoasError, match="problem|above 1"):
        raise error
