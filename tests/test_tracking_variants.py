"""The tracker's variants and what each needs (msdoas.tracking.variants): the declarations
the track stage, the rules, tune and the config schema read instead of variant names."""

from __future__ import annotations

import copy
import dataclasses

import pytest

from msdoas.config import load_config, load_schema, validate_config
from msdoas.errors import ConfigError
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.variants import APPEARANCE_KEYS, VARIANTS, needs_of, reads_setting


@pytest.mark.parametrize("variant, features, head, keys", [
    ("motion", False, False, ()),
    ("ssdoas", True, False, APPEARANCE_KEYS),
    ("msdoas", True, True, APPEARANCE_KEYS),
])
def test_each_variant_declares_what_it_needs(variant, features, head, keys):
    needs = needs_of(variant)
    assert (needs.features, needs.head, needs.appearance_keys) == (features, head, keys)
    assert [k for k in APPEARANCE_KEYS if reads_setting(variant, k)] == list(keys)
    # The motion keys are read by every variant.
    assert all(reads_setting(variant, k) for k in ("max_cost", "min_hits", "coast_frames"))


def test_the_declarations_name_real_settings_and_variants():
    assert set(APPEARANCE_KEYS) <= {f.name for f in dataclasses.fields(TrackerSettings)}
    assert VARIANTS == ("msdoas", "ssdoas", "motion")  # the default first
    with pytest.raises(ValueError, match=r"one of \('msdoas', 'ssdoas', 'motion'\), not 'colour'"):
        needs_of("colour")
    with pytest.raises(ValueError, match="not 'colour'"):
        reads_setting("colour", "reid")


def test_the_schema_takes_its_variants_from_the_declarations(monkeypatch):
    """The variant enums and the per-variant settings of the config schema are filled in
    from :data:`VARIANTS` (the schema file lists none): a variant added is allowed."""
    def variants_of(schema):
        tracker = schema["properties"]["tracker"]["properties"]
        return (tracker["variants"]["items"]["enum"],
                schema["properties"]["interpolation"]["properties"]["variants"]["items"]["enum"],
                list(tracker["variant_settings"]["properties"]))

    assert variants_of(load_schema()) == (list(VARIANTS),) * 3
    monkeypatch.setattr("msdoas.tracking.variants.VARIANTS", (*VARIANTS, "colour"))
    assert variants_of(load_schema()) == ([*VARIANTS, "colour"],) * 3


@pytest.mark.parametrize("section, edit, message", [
    ("tracker", {"variants": ["msdoas", "colour"]},
     "config key 'tracker.variants[1]': 'colour' is not one of"),
    ("interpolation", {"variants": ["colour"]},
     "config key 'interpolation.variants[0]': 'colour' is not one of"),
    ("tracker", {"variant_settings": {"colour": {"max_cost": 0.5}}},
     "config key 'tracker.variant_settings.colour' is unknown. Allowed keys here: msdoas, "
     "ssdoas, motion"),
])
def test_an_unknown_variant_in_the_config_is_refused_naming_the_key(section, edit, message):
    config = copy.deepcopy(load_config())
    config[section].update(edit)
    with pytest.raises(ConfigError) as refused:
        validate_config(config)
    assert message in str(refused.value)


def test_a_settings_swap_runs_one_strategy_with_another_variants_settings():
    """``ssdoas@msdoas``: ssdoas's strategy and needs, msdoas's tracker.variant_settings,
    and only the keys ssdoas reads; ``all`` tracks it where both variants run."""
    from msdoas.settings import stage_settings
    from msdoas.tracking.variants import (settings_swaps, settings_variant_of, strategy_of)
    assert settings_swaps(["msdoas", "ssdoas", "motion"]) == ["ssdoas@msdoas"]
    assert settings_swaps(["msdoas", "motion"]) == []
    assert (strategy_of("ssdoas@msdoas"), settings_variant_of("ssdoas@msdoas")) == (
        "ssdoas", "msdoas")
    assert needs_of("ssdoas@msdoas") == needs_of("ssdoas")
    with pytest.raises(ValueError, match="must be one of"):
        needs_of("ssdoas@nothing")
    edited = load_config()
    edited["tracker"]["variant_settings"] = {"msdoas": {"max_cost": 0.55, "reid": False},
                                             "ssdoas": {"max_cost": 0.95}}
    sequence = "SYN-01-FRCNN"
    swapped = stage_settings(edited, "track", sequence=sequence, variant="ssdoas@msdoas")
    assert swapped["max_cost"] == 0.55 and swapped["reid"] is False
    assert stage_settings(edited, "track", sequence=sequence, variant="ssdoas")["max_cost"] == 0.95
    assert set(swapped) == set(stage_settings(edited, "track", sequence=sequence,
                                              variant="ssdoas"))
