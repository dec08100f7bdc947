"""The one place config -> each stage's settings (msdoas.settings): every rule passes its
stage complete settings, and each typed settings class has the config's values as defaults
(one definition in effect)."""

from __future__ import annotations

import copy
import dataclasses
import json

import pytest

from msdoas.config import load_config, settings_from_section
from msdoas.crops import CropSettings
from msdoas.embedding.inference import InferenceSettings
from msdoas.embedding.training import TrainSettings
from msdoas.errors import ConfigError
from msdoas.head.training import HeadSettings
from msdoas.settings import reference_heads, HEAD_SEED_STRIDE, STAGES, head_seed, settings_json, stage_settings
from msdoas.splits import SplitSettings
from msdoas.tracking.interpolation import InterpolationSettings
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracklets import TrackletSettings
from msdoas.tuning import TuneSettings

#: stage -> (typed settings class, the context of one of its jobs)
TYPED = {
    "crops": (CropSettings, {}),
    "split": (SplitSettings, {}),
    "train-embedding": (TrainSettings, {}),
    "embed": (InferenceSettings, {}),
    "embed-detections": (InferenceSettings, {}),
    "tracklets": (TrackletSettings, {}),
    "tracklet-summary": (TrackletSettings, {}),
    "train-head": (HeadSettings, {"train_set": "TR1"}),
    "tune": (TuneSettings, {"sequences": ["SYN-15-DPM", "SYN-15-FRCNN"]}),
    "transfer": (TuneSettings, {"sequences": ["SYN-15-FRCNN"], "variant": "msdoas"}),
    "track": (TrackerSettings, {"sequence": "SYN-08-FRCNN"}),
    "interpolate": (InterpolationSettings, {}),
}
UNTYPED = {"preview": ("preview", "frames"), "overlay": ("tracker", "overlay_frames")}


@pytest.fixture(scope="module")
def config() -> dict:
    return load_config()


def test_every_stage_is_typed_or_a_plain_value():
    assert set(STAGES) == set(TYPED) | set(UNTYPED)


@pytest.mark.parametrize("stage", list(TYPED))
def test_stage_settings_are_exactly_the_classes_fields(config, stage):
    cls, context = TYPED[stage]
    section = stage_settings(config, stage, **context)
    names = {f.name for f in dataclasses.fields(cls)}
    assert set(section) - names == set(), "keys the class does not know"
    assert names - set(section) == set(), "fields the rule would leave to the defaults"
    passed = json.loads(settings_json(config, stage, **context))  # what the rule passes
    assert passed == json.loads(json.dumps(section))
    assert list(passed) == sorted(section)  # sorted keys: a stable param


@pytest.mark.parametrize("stage", [s for s in TYPED
                                   if TYPED[s][0] not in (TrackletSettings, TuneSettings)])
def test_defaults_are_the_configs_values(config, stage):
    cls, context = TYPED[stage]
    assert cls.from_config(stage_settings(config, stage, **context)) == cls()


def test_tracklet_defaults_are_the_configs_values(config):
    """sizes is stored as sorted (split, size) pairs: from_config builds that form."""
    from_config = TrackletSettings.from_config(stage_settings(config, "tracklets"))
    default = TrackletSettings()
    assert from_config.sizes == tuple(sorted(config["tracklets"]["sizes"].items()))
    for field in dataclasses.fields(TrackletSettings):
        if field.name != "sizes":
            assert getattr(from_config, field.name) == getattr(default, field.name), field.name
    assert dict(default.sizes) == dict(from_config.sizes)  # the same sizes...


def test_tracklet_defaults_equal_the_configs_settings_exactly(config):
    assert TrackletSettings.from_config(stage_settings(config, "tracklets")) == \
        TrackletSettings()


@pytest.mark.parametrize("stage", list(UNTYPED))
def test_plain_value_stages(config, stage):
    section, key = UNTYPED[stage]
    assert stage_settings(config, stage) == config[section][key]
    assert isinstance(stage_settings(config, stage), int)


def test_tune_settings_are_the_validation_sequences_track_settings(config):
    from msdoas.pipeline import validation_sequences
    names = [ref.name for ref in validation_sequences(config)]
    bases = range(15, 15 + config["synth"]["val_sequences"])
    assert names == [f"SYN-{b}-{d}" for b in bases for d in ("DPM", "FRCNN", "SDP")]
    tune = TuneSettings.from_config(stage_settings(config, "tune", sequences=names))
    assert list(tune.sequences) == names
    assert tune.sequences["SYN-15-DPM"] == stage_settings(config, "track",
                                                          sequence="SYN-15-DPM")
    tuned = copy.deepcopy(config)  # the search starts from the shared settings
    tuned["tracker"]["variant_settings"] = {"ssdoas": {"max_cost": 0.85}}
    assert stage_settings(tuned, "tune", sequences=names) == \
        stage_settings(config, "tune", sequences=names)
    assert tune.grid == config["tuning"]["grid"] and tune.rounds == config["tuning"]["rounds"]
    assert "appearance_weight" in tune.grid_for("ssdoas")
    assert "appearance_weight" not in tune.grid_for("motion")


def test_a_variants_own_settings_override_only_its_track_jobs(config):
    tuned = copy.deepcopy(config)
    tuned["tracker"]["variant_settings"]["motion"] = {"max_cost": 0.85, "min_hits": 2}
    motion = stage_settings(tuned, "track", sequence="SYN-08-SDP", variant="motion")
    msdoas = stage_settings(tuned, "track", sequence="SYN-08-SDP", variant="msdoas")
    assert (motion["max_cost"], motion["min_hits"]) == (0.85, 2)
    assert msdoas == stage_settings(config, "track", sequence="SYN-08-SDP", variant="msdoas")
    assert "variant_settings" not in motion


def test_a_track_job_gets_only_the_keys_its_variant_reads(config):
    """motion reads no appearance key, so a change to one never reruns its jobs; tune's
    settings (no variant) keep every key."""
    from msdoas.tracking.variants import APPEARANCE_KEYS
    motion = stage_settings(config, "track", sequence="SYN-08-SDP", variant="motion")
    ssdoas = stage_settings(config, "track", sequence="SYN-08-SDP", variant="ssdoas")
    assert not set(APPEARANCE_KEYS) & set(motion)
    assert set(APPEARANCE_KEYS) <= set(ssdoas)
    assert set(ssdoas) - set(motion) == set(APPEARANCE_KEYS)
    tune = stage_settings(config, "tune", sequences=["SYN-15-SDP"])["sequences"]["SYN-15-SDP"]
    assert set(APPEARANCE_KEYS) <= set(tune)


def test_track_settings_resolve_the_detectors_thresholds(config):
    frcnn = stage_settings(config, "track", sequence="SYN-08-FRCNN")
    dpm = stage_settings(config, "track", sequence="SYN-08-DPM")
    plain = stage_settings(config, "track", sequence="TUD-Campus")
    scores = config["tracker"]["detector_scores"]
    assert [dpm["low_score"], dpm["high_score"]] == scores["DPM"]
    assert [frcnn["low_score"], frcnn["high_score"]] == scores["FRCNN"]
    assert [plain["low_score"], plain["high_score"]] == scores["default"]
    assert dpm != frcnn
    assert {k for k in dpm if dpm[k] != frcnn[k]} == {"low_score", "high_score"}
    assert frcnn["memory"] == config["tracklets"]["T"]
    for settings in (frcnn, dpm, plain):
        assert not {"overlay_frames", "real_sequences", "variants", "detector_scores",
                    "head", "splits"} & set(settings)
        TrackerSettings.from_config(settings)  # each one a complete, valid job


def test_a_per_set_override_changes_only_that_sets_head(config):
    edited = copy.deepcopy(config)
    edited["head"]["per_set"] = {"TR3": {"lr": 0.1, "epochs": 12}}
    base = {s: stage_settings(config, "train-head", train_set=s)
            for s in ("TR1", "TR2", "TR3", "TR4", "TR5")}
    for train_set, settings in base.items():
        after = stage_settings(edited, "train-head", train_set=train_set)
        if train_set == "TR3":
            assert after == {**settings, "lr": 0.1, "epochs": 12}
        else:
            assert after == settings
    assert "per_set" not in base["TR1"]


def test_head_seeds_are_runs_of_the_one_seed(config):
    """Run 0 (the default head.seed) trains TRi from seed + i; every run and set has its own
    seed; the seed reaches the job as --seed, not as a setting, so it reruns no stage but
    the heads."""
    sets = ("TR1", "TR2", "TR3", "TR4", "TR5")
    assert config["head"]["seed"] == 0
    assert [head_seed(config, s) for s in sets] == [config["seed"] + i for i in range(1, 6)]
    runs = {(s, r): head_seed(config, s, run=r) for s in sets for r in range(4)}
    assert len(set(runs.values())) == len(runs)
    assert runs["TR4", 2] == config["seed"] + 4 + 2 * HEAD_SEED_STRIDE
    edited = copy.deepcopy(config)
    edited["head"]["seed"] = 2
    edited["head"]["per_set"] = {"TR3": {"seed": 5}}
    assert head_seed(edited, "TR4") == runs["TR4", 2]
    assert head_seed(edited, "TR3") == config["seed"] + 3 + 5 * HEAD_SEED_STRIDE
    assert head_seed(edited, "TR4", run=1) == runs["TR4", 1]  # the spread names its run
    for s in sets:
        assert "seed" not in stage_settings(edited, "train-head", train_set=s)
        assert (stage_settings(edited, "train-head", train_set=s)
                == stage_settings(config, "train-head", train_set=s))


def test_the_literal_head_gets_the_concat_contrast_and_the_ablation_epochs(config):
    literal = stage_settings(config, "train-head", train_set="TR5", reference="concat")
    assert literal == {**stage_settings(config, "train-head", train_set="TR5"),
                       "contrast": "concat",
                       "epochs": config["evaluation"]["ablation_epochs"]}
    assert HeadSettings.from_config(literal).arch().contrast == "concat"
    # The distance-set baseline trains exactly as the heads (head.epochs).
    baseline = stage_settings(config, "train-head", train_set="TR4", reference="distances")
    assert baseline["epochs"] == config["head"]["epochs"]
    edited = copy.deepcopy(config)
    edited["evaluation"]["ablation_epochs"] = 7
    assert stage_settings(edited, "train-head", train_set="TR5", reference="concat")["epochs"] == 7
    assert (stage_settings(edited, "train-head", train_set="TR5")
            == stage_settings(config, "train-head", train_set="TR5"))


def test_the_paper_and_lstm_reference_heads_change_only_their_own_keys(config):
    default = stage_settings(config, "train-head", train_set="TR4")
    paper = stage_settings(config, "train-head", train_set="TR4", reference="paper")
    assert {k for k in default if paper[k] != default[k]} <= {"contrast", "optimizer", "lr",
                                                               "weight_decay"}
    assert (paper["contrast"], paper["optimizer"], paper["lr"]) == ("interaction", "adagrad",
                                                                    0.05)
    lstm = stage_settings(config, "train-head", train_set="TR4", reference="lstm")
    assert lstm == {**default, "contrast": "coherence"}
    names = reference_heads(config)
    assert "paper-TR4" in names and len(names) == len(set(names))


def test_the_ablation_heads_are_trained_only_where_asked(config):
    """The literal concat head and the default-plus-LSTM head are ablations with a known
    answer: ``all`` trains them only when the config names their sets."""
    edited = copy.deepcopy(config)
    edited["evaluation"].update(ablation_train_set=None, lstm_train_sets=[],
                                baseline_train_set="TR4", paper_train_sets=["TR4"])
    assert reference_heads(edited) == ["distances-TR4", "paper-TR4"]
    edited["evaluation"].update(ablation_train_set="TR5", lstm_train_sets=["TR4", "TR5"])
    assert reference_heads(edited) == ["concat-TR5", "distances-TR4", "lstm-TR4", "lstm-TR5",
                                       "paper-TR4"]


def test_unknown_stage_and_strict_settings(config):
    with pytest.raises(KeyError, match="no settings for stage 'nonsense'"):
        stage_settings(config, "nonsense")
    with pytest.raises(ConfigError, match=r"CropSettings: unknown settings \['classs'\]. "
                                          r"Allowed: classes, min_visibility"):
        settings_from_section(CropSettings, {"classs": [1]})
    # Missing keys take the defaults; lists become tuples.
    assert settings_from_section(CropSettings, {"classes": [1, 7]}) == CropSettings(
        classes=(1, 7))
    assert settings_from_section(SplitSettings, {}) == SplitSettings()
