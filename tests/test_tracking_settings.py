"""One tracking job's settings (msdoas.tracking.settings): the defaults, strict reading of a
stage's settings, and the reported-box choice checked."""

from __future__ import annotations

import dataclasses

import pytest

from msdoas.config import load_config
from msdoas.errors import ConfigError
from msdoas.tracking.settings import REPORT_BOXES, TrackerSettings


def test_tracker_settings_are_strict_and_carry_the_memory():
    settings = TrackerSettings.from_config({"low_score": -1.0, "high_score": 0.3, "memory": 7})
    assert (settings.low_score, settings.high_score, settings.memory) == (-1.0, 0.3, 7)
    assert settings.min_hits == TrackerSettings().min_hits  # left out: the default
    with pytest.raises(ConfigError, match=r"unknown settings \['detector_scores'\]"):
        TrackerSettings.from_config({"detector_scores": {"default": [0.1, 0.5]}})


def test_the_defaults_are_config_yamls_values_and_frozen():
    """A by-hand ``--settings`` that leaves keys out gets config.yaml's values."""
    config = load_config()
    tracker, defaults = config["tracker"], TrackerSettings()
    shared = {f.name for f in dataclasses.fields(TrackerSettings)} & set(tracker)
    assert {"appearance_weight", "max_cost", "coast_frames", "report_box", "bf16"} <= shared
    assert {k: getattr(defaults, k) for k in shared} == {k: tracker[k] for k in shared}
    assert [defaults.low_score, defaults.high_score] == tracker["detector_scores"]["default"]
    assert defaults.memory == config["tracklets"]["T"]
    assert TrackerSettings.from_config({}) == defaults
    with pytest.raises(dataclasses.FrozenInstanceError):
        defaults.max_cost = 0.1


def test_from_config_names_every_allowed_key():
    with pytest.raises(ConfigError) as refused:
        TrackerSettings.from_config({"max_cost": 0.5, "colour": 1, "detector_scores": {}})
    message = str(refused.value)
    assert "TrackerSettings: unknown settings ['colour', 'detector_scores']" in message
    allowed = message.split("Allowed: ", 1)[1].split(", ")
    assert allowed == [f.name for f in dataclasses.fields(TrackerSettings)]


@pytest.mark.parametrize("report_box", REPORT_BOXES)
def test_report_box_takes_its_choices(report_box):
    assert TrackerSettings.from_config({"report_box": report_box}).report_box == report_box


def test_report_box_refuses_anything_else():
    with pytest.raises(ValueError, match=r"report_box must be one of \('detection', 'kalman'\), "
                                         r"not 'mean'"):
        TrackerSettings(report_box="mean")
    with pytest.raises(ValueError, match="report_box"):
        TrackerSettings.from_config({"report_box": "Detection"})
