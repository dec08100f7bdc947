"""Scenes that several tracking test files (tests/test_tracking_*.py) track."""

from __future__ import annotations

import pandas as pd


def walkers(frames: int = 40, miss: bool = True) -> pd.DataFrame:
    """Three people walking straight, one of them missed in frames 20-23 (``miss``)."""
    rows = []
    for f in range(1, frames + 1):
        for ident, (x0, vx) in enumerate([(50, 4), (300, -3), (150, 0.5)], start=1):
            if miss and ident == 2 and 20 <= f <= 23:
                continue
            rows.append((f, ident, x0 + vx * f, 100.0 + 20 * ident, 40.0, 100.0, 0.9))
    return pd.DataFrame(rows, columns=["frame", "id", "x", "y", "w", "h", "score"])
