"""Config validation: unknown keys, wrong types and out-of-range values stop the run early."""

from __future__ import annotations

import copy

import pytest
import yaml

from msdoas.config import DEFAULT_CONFIG, load_config, load_schema, validate_config
from msdoas.errors import ConfigError


@pytest.fixture()
def config() -> dict:
    return copy.deepcopy(load_config())


def test_default_config_is_valid_and_documented_in_the_schema(config):
    from msdoas.config import load_schema
    schema = load_schema()

    def walk(cfg: dict, node: dict, path: str) -> None:
        for key, value in cfg.items():
            sub = node.get("properties", {}).get(key) or node["additionalProperties"]
            assert "description" in sub or sub.get("type") == "object", f"{path}{key}"
            if isinstance(value, dict):
                walk(value, sub, f"{path}{key}.")

    walk(config, schema, "")


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.update(sed=1), "config key 'sed' is unknown"),
    (lambda c: c["synth"].update(frame=[1, 2]), "config key 'synth.frame' is unknown"),
    (lambda c: c["synth"].update(train_sequences="seven"), "'synth.train_sequences': 'seven' is not of type 'integer'"),
    (lambda c: c["synth"].update(lookalike_fraction=1.5), "range [0, 1]"),
    (lambda c: c["synth"].update(frames=[1, 10]), "'synth.frames[0]'"),
    (lambda c: c["synth"].update(frames=[300, 200]), "has min > max"),
    (lambda c: c["synth"].update(detectors=["YOLO"]), "one of 'DPM', 'FRCNN', 'SDP'"),
    (lambda c: c.update(device="gpu"), "'device': 'gpu' is not one of"),
    (lambda c: c["dataset"].pop("root"), "'root' is a required property"),
    (lambda c: c["tracklets"].update(N=8), "'tracklets.N': 8 intruders with T=15"),
    (lambda c: c["tracklets"].update(T=0), "'tracklets.T': 0 is less than the minimum of 1"),
    (lambda c: c["tracklets"].update(F=0), "'tracklets.F': 0 is less than the minimum"),
    (lambda c: c["tracklets"]["sizes"].update(val=1), "'tracklets.sizes.val'"),
    (lambda c: c["embedding"].update(margins=[0.7, 0.3]), "needs the positive margin below"),
    (lambda c: c["crops"].update(min_visibility=1.2), "'crops.min_visibility': 1.2 is greater"),
    (lambda c: c["tracker"].update(appearance_weight=1.5), "'tracker.appearance_weight': 1.5 "
     "is greater than the maximum of 1. Allowed: type number; range [0, 1]"),
    (lambda c: c["tracker"].update(max_cost=-0.1), "'tracker.max_cost': -0.1 is less than"),
    (lambda c: c["tracker"]["detector_scores"].update(SDP=[0.6, 0.2]), "has low > high"),
    (lambda c: c["head"].update(per_set={"TR9": {"lr": 0.1}}),
     "'head.per_set.TR9' is unknown. Allowed keys here: names matching ^TR[1-5]$"),
    (lambda c: c["head"].update(per_set={"TR3": {"learning_rate": 0.1}}),
     "'head.per_set.TR3.learning_rate' is unknown. Allowed keys here: hidden, contrast"),
    (lambda c: c["head"].update(per_set={"TR3": {"lr": 0}}), "'head.per_set.TR3.lr': 0 is"),
    (lambda c: c["tracker"].update(variant_settings={"msdoas": {"head": "TR4"}}),
     "'tracker.variant_settings.msdoas.head' is unknown"),
    (lambda c: c["tracker"].update(variant_settings={"sort": {}}),
     "'tracker.variant_settings.sort' is unknown"),
    (lambda c: c["tracker"].update(variant_settings={"motion": {"max_cost": 2}}),
     "'tracker.variant_settings.motion.max_cost': 2 is greater than the maximum of 1"),
    (lambda c: c["tracker"].update(report_box="mean"), "'tracker.report_box': 'mean' is not one"),
    (lambda c: c["tuning"]["grid"].update(speed=[1]), "'tuning.grid.speed' is unknown"),
    (lambda c: c["tuning"]["grid"].update(min_hits=[0, 2]),
     "'tuning.grid.min_hits[0]': 0 is less than the minimum of 1"),
    (lambda c: c["tuning"]["grid"].update(reid=[]), "'tuning.grid.reid': [] should be non-empty"),
])
def test_bad_values_name_the_key_and_the_allowed_range(config, edit, message):
    edit(config)
    with pytest.raises(ConfigError) as info:
        validate_config(config)
    assert message in str(info.value)


def test_load_config_reports_bad_files(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    assert yaml.safe_load(DEFAULT_CONFIG.read_text())["seed"] == 17


def test_strings_from_the_command_line_are_parsed_as_the_schema_types():
    """``snakemake --config tracker='{appearance_weight: 0.5}'`` hands nested values over
    as strings; they are parsed where the schema wants a number or a boolean."""
    from msdoas.config import coerce_strings
    config = load_config()
    config["tracker"].update(appearance_weight="0.5", max_age="12", gating="false",
                             bf16="auto")
    config["head"]["bf16"] = "true"
    config["embedding"]["compile"] = "false"
    config["dataset"]["root"] = "/data/MOT17"  # a string the schema allows stays one
    validate_config(config)
    assert config["tracker"]["appearance_weight"] == 0.5
    assert config["tracker"]["max_age"] == 12 and isinstance(config["tracker"]["max_age"], int)
    assert config["tracker"]["gating"] is False and config["tracker"]["bf16"] == "auto"
    assert config["head"]["bf16"] is True and config["embedding"]["compile"] is False
    assert config["dataset"]["root"] == "/data/MOT17"
    # per_set overrides (pattern properties) and list items are parsed too.
    per_set = coerce_strings({"per_set": {"TR3": {"lr": "0.1"}}, "hidden": "64"},
                             load_schema()["properties"]["head"])
    assert per_set == {"per_set": {"TR3": {"lr": 0.1}}, "hidden": 64}
    sizes = coerce_strings(["200", "300"], load_schema()["properties"]["synth"]["properties"]
                           ["frames"])
    assert sizes == [200, 300]
    # The per-variant settings and the tuning grid take the tracker keys' own types.
    tuned = load_config()
    tuned["tracker"]["variant_settings"] = {"motion": {"max_cost": "0.8", "reid": "false"}}
    tuned["tuning"]["grid"] = {"min_hits": ["2", "3"]}
    validate_config(tuned)
    assert tuned["tracker"]["variant_settings"]["motion"] == {"max_cost": 0.8, "reid": False}
    assert tuned["tuning"]["grid"] == {"min_hits": [2, 3]}
    # What does not parse still fails, naming the key.
    bad = load_config()
    bad["tracker"]["appearance_weight"] = "high"
    with pytest.raises(ConfigError, match="'tracker.appearance_weight': 'high' is not of type"):
        validate_config(bad)


def _given(edit) -> tuple[dict, list[str]]:
    """config.yaml with ``edit`` applied on top (as --config would), then resolved."""
    from msdoas.config import share_changed_tracker_values
    base = yaml.safe_load(DEFAULT_CONFIG.read_text())
    given = copy.deepcopy(base)
    edit(given["tracker"])
    return given, share_changed_tracker_values(given, base)


def test_a_changed_shared_tracker_value_acts_on_every_variant():
    config, applied = _given(lambda t: t.update(appearance_weight=0.55, max_age=12))
    own = config["tracker"]["variant_settings"]
    assert own["msdoas"]["appearance_weight"] == own["ssdoas"]["appearance_weight"] == 0.55
    assert "appearance_weight" not in own["motion"]  # motion never had its own value
    assert own["msdoas"]["max_age"] == own["ssdoas"]["max_age"] == own["motion"]["max_age"] == 12
    assert len(applied) == 5 and all("(given) applies to" in line for line in applied)
    assert any(line.startswith("tracker.max_age: 12 (given) applies to motion") for line in applied)


def test_a_variants_own_changed_value_wins_and_unchanged_values_shadow_nothing():
    def edit(tracker):
        tracker["appearance_weight"] = 0.55
        tracker["variant_settings"]["msdoas"]["appearance_weight"] = 0.45
    config, applied = _given(edit)
    own = config["tracker"]["variant_settings"]
    assert own["msdoas"]["appearance_weight"] == 0.45  # the variant's own, changed too
    assert own["ssdoas"]["appearance_weight"] == 0.55
    # A full copy of config.yaml (every shared value as it is) changes nothing.
    untouched, none = _given(lambda t: None)
    assert none == [] and untouched == yaml.safe_load(DEFAULT_CONFIG.read_text())


def test_a_by_hand_config_file_resolves_like_the_workflow(tmp_path):
    edited = yaml.safe_load(DEFAULT_CONFIG.read_text())
    edited["tracker"]["reid_similarity"] = 0.8
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(edited))
    own = load_config(path)["tracker"]["variant_settings"]
    assert own["msdoas"]["reid_similarity"] == own["ssdoas"]["reid_similarity"] == 0.8
