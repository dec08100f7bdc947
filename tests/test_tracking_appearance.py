"""The tracker variants as appearance strategies (msdoas.tracking.appearance): each one as
its variant declares it, and how each scores a track against a detection (single-shot DoAS,
the MS-DoAS head's batched and cached path)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from msdoas.doas import history_coherence_from_squared, single_shot_doas_matrix
from msdoas.head.model import HeadArch, MSDoASHead
from msdoas.tracking.appearance import (STRATEGIES, MotionOnly, MultiShot, SingleShot,
                                        make_appearance)
from msdoas.tracking.head_inference import HeadInference
from msdoas.tracking.run import track_detections
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker
from msdoas.tracking.variants import VARIANTS, needs_of
from tracking_helpers import walkers


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_strategy_is_what_its_variant_declares(variant):
    """The tracker reads ``uses_features`` off its strategy, the stage and the rules read
    :data:`~msdoas.tracking.variants.NEEDS`: the two must agree, and a head is asked for
    exactly where one is declared."""
    needs = needs_of(variant)
    assert STRATEGIES[variant].uses_features == needs.features
    if needs.head:
        with pytest.raises(ValueError, match="needs a trained MS-DoAS head"):
            make_appearance(variant)
    else:
        assert type(make_appearance(variant)) is STRATEGIES[variant]


def test_variants_name_the_strategies():
    assert set(VARIANTS) == {"msdoas", "ssdoas", "motion"} and VARIANTS[0] == "msdoas"
    assert type(make_appearance("motion")) is MotionOnly
    assert type(make_appearance("ssdoas")) is SingleShot
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    multi = make_appearance("msdoas", head, memory=4, bf16=False)
    assert type(multi) is MultiShot and multi.memory_length == 4
    assert isinstance(multi.scorer, HeadInference) and not multi.scorer.bf16
    with pytest.raises(ValueError, match="needs a trained MS-DoAS head"):
        make_appearance("msdoas")
    with pytest.raises(ValueError, match="tracker variant must be one of"):
        make_appearance("colour")
    tracker = Tracker(TrackerSettings(memory=6, bf16=False), "msdoas", head)
    assert tracker.appearance.memory_length == 6  # T comes from the settings


def test_appearance_variants_need_features():
    box = np.array([[10.0, 10.0, 20.0, 50.0]])
    for variant in ("ssdoas", "msdoas"):
        head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
        tracker = Tracker(TrackerSettings(bf16=False), variant, head)
        with pytest.raises(ValueError, match="uses appearance"):
            tracker.update(box, np.array([0.9]))
        with pytest.raises(ValueError, match="1 boxes but 2 features"):
            tracker.update(box, np.array([0.9]), np.zeros((2, 8), np.float32))
    # The motion tracker ignores features.
    assert len(Tracker(TrackerSettings(min_hits=1), "motion").update(
        box, np.array([0.9]), np.zeros((5, 8), np.float32))) == 1


def test_single_shot_strategy_compares_each_tracks_latest_feature():
    rng = np.random.default_rng(5)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0), "ssdoas")
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50]])
    latest = None
    for frame in range(3):
        latest = rng.normal(size=(2, 6)).astype(np.float32)
        tracker.update(boxes + frame, np.full(2, 0.9), latest)
    strategy = tracker.appearance
    np.testing.assert_array_equal(strategy.latest, latest)  # one row per track, in order
    detections = rng.normal(size=(3, 6)).astype(np.float32)
    strategy.begin_frame(detections)
    feasible = np.array([[True, True, False], [False, False, False]])
    got = strategy.similarity(feasible, np.arange(3))
    np.testing.assert_allclose(got[0], single_shot_doas_matrix(latest[:1], detections)[0])
    assert not got[1].any()  # a track with no feasible pair is not scored


def test_young_tracks_use_the_single_shot_doas():
    """Until a track has T observations the multi-shot strategy falls back on the
    single-shot DoAS of its latest feature (the paper's hint for young tracks)."""
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    rng = np.random.default_rng(2)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0, bf16=False,
                                      memory=5), "msdoas", head)
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50]])
    for frame in range(2):
        last = rng.normal(size=(2, 8)).astype(np.float32)
        tracker.update(boxes + frame, np.full(2, 0.9), last)
    memory = tracker.appearance.memory
    assert memory.observed.tolist() == [2, 2] and len(memory) == len(tracker.state) == 2
    np.testing.assert_array_equal(memory.latest, last)
    detections = rng.normal(size=(3, 8)).astype(np.float32)
    tracker.appearance.begin_frame(detections)
    got = tracker.appearance.similarity(np.ones((2, 3), bool), np.arange(3))
    np.testing.assert_allclose(got, single_shot_doas_matrix(last, detections), rtol=1e-6)


def _all_pairs(tracker: Tracker, detections: np.ndarray) -> np.ndarray:
    """The DoAS of every track against every detection, as the tracker's strategy gives it."""
    tracker.appearance.begin_frame(detections)
    return tracker.appearance.similarity(np.ones((len(tracker.state), len(detections)), bool),
                                         np.arange(len(detections)))


def test_msdoas_variant_encodes_each_track_once_per_frame(lstm_batches):
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    truth = walkers(30)
    features = np.random.default_rng(0).normal(0, 0.05, size=(len(truth), 8))
    features += truth["id"].to_numpy()[:, None] * 2.0  # identity-coloured features
    lstm_batches.clear()
    # With appearance weight 0.9 > max_cost no pair is settled by motion alone (see
    # settled_pairs): every mature track is scored in every frame.
    settings = TrackerSettings(min_hits=1, appearance_weight=0.9, max_cost=0.85, memory=5)
    tracker = Tracker(settings, "msdoas", head)
    track_detections(tracker, truth, features, 30)
    # One batched LSTM call per frame once tracks have 5 observations, with every mature
    # track in it (3 people, padded to a batch of 8), never one call per pair.
    assert lstm_batches and set(lstm_batches) == {8}
    assert len(lstm_batches) <= 30
    with pytest.raises(ValueError, match="needs a trained MS-DoAS head"):
        Tracker(TrackerSettings(), "msdoas")


def test_unchanged_histories_are_not_encoded_again(lstm_batches):
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    rng = np.random.default_rng(0)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0, bf16=False,
                                      memory=3), "msdoas", head)
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50], [200.0, 10, 20, 50]])
    for frame in range(4):
        tracker.update(boxes + frame, np.full(3, 0.9), rng.normal(size=(3, 8)).astype(np.float32))
    detections = rng.normal(size=(4, 8)).astype(np.float32)
    lstm_batches.clear()
    first = _all_pairs(tracker, detections)
    again = _all_pairs(tracker, detections)
    assert lstm_batches == [8]  # the 3 tracks once (padded to 8), then from the cache
    np.testing.assert_array_equal(first, again)
    # A frame that sees only the first two people: the third keeps its history, and its
    # cached F(a) is still what encoding that history gives.
    tracker.update(boxes[:2] + 4, np.full(2, 0.9), rng.normal(size=(2, 8)).astype(np.float32))
    memory = tracker.appearance.memory
    np.testing.assert_array_equal(memory.agent_fresh, [False, False, True])
    with torch.no_grad():
        fresh = head.encode_projected(torch.from_numpy(memory.history[2:3])).numpy()
    np.testing.assert_allclose(memory.agent[2:3], fresh, rtol=1e-6, atol=1e-7)
    lstm_batches.clear()
    _all_pairs(tracker, detections)
    assert lstm_batches == [8]  # one batch for the two matched tracks


@pytest.mark.parametrize("contrast", ["distance_sets", "coherence", "evidence", "interaction",
                                      "concat"])
def test_cached_projections_give_the_heads_own_doas(contrast):
    """The tracker keeps projected features (and, for the evidence contrasts, the raw last
    T features and their norms; for the coherence one, their squared distances, updated a
    slot at a time as the ring wraps) and splits the FC layers; the DoAS it uses must equal
    the head's plain forward pass over the raw last-T features."""
    torch.manual_seed(1)
    head = MSDoASHead(HeadArch(feature_dim=12, hidden=6, contrast=contrast,
                               contrast_hidden=5, memory=4, evidence_hidden=3,
                               coherence_hidden=4)).eval()
    if contrast in ("evidence", "coherence"):
        with torch.no_grad():  # its LSTM branch starts silent: give it weights
            torch.nn.init.normal_(head.fc[2].weight)
    rng = np.random.default_rng(1)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0, bf16=False,
                                      memory=4), "msdoas", head)
    raw: dict[int, list[np.ndarray]] = {}
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50], [200.0, 10, 20, 50]])
    for frame in range(6):
        feats = rng.normal(size=(3, 12)).astype(np.float32) / 3  # distances not saturated
        out = tracker.update(boxes + frame, np.full(3, 0.9), feats)
        for (tid, _, _), f in zip(sorted(out, key=lambda o: o[0]), feats):
            raw.setdefault(tid, []).insert(0, f)
    memory = tracker.appearance.memory
    assert (memory.observed >= 4).all()  # every track is mature
    detections = rng.normal(size=(5, 12)).astype(np.float32) / 3
    got = _all_pairs(tracker, detections)
    for a, track_id in enumerate(tracker.state.ids.tolist()):
        history = torch.from_numpy(np.stack(raw[track_id][:4]))
        with torch.no_grad():
            want = head.doas(torch.from_numpy(detections),
                             history.unsqueeze(0).expand(5, -1, -1)).numpy()
        np.testing.assert_allclose(got[a], want, rtol=1e-4, atol=1e-5)
    # The bf16 LSTM (where the CPU has it) stays within bf16 rounding of the fp32 values
    # (the cached fp32 F(a) dropped, so that the bf16 copy encodes them again).
    tracker.appearance.scorer = HeadInference(head, bf16=True)
    tracker.appearance.memory.agent_fresh[:] = False
    rounded = _all_pairs(tracker, detections)
    np.testing.assert_allclose(rounded, got, atol=0.03)


def test_ring_distances_of_unscored_hits_are_rewritten_when_the_track_is_scored():
    """A hit only marks its ring slot stale; when the track is next scored, every stale
    row of its ring distances is rewritten, so they equal the ring's own tanh distances
    however many hits (and ring wraps) went unscored."""
    torch.manual_seed(4)
    head = MSDoASHead(HeadArch(feature_dim=6, contrast="distance_sets", memory=3,
                               evidence_hidden=4, coherence_hidden=4)).eval()
    strategy = MultiShot(head, memory=3)
    rng = np.random.default_rng(4)
    strategy.begin_frame(rng.normal(size=(2, 6)).astype(np.float32))
    strategy.born(np.arange(2))
    for hits in range(1, 8):  # unscored hits: the ring wraps twice
        strategy.begin_frame(rng.normal(size=(2, 6)).astype(np.float32))
        strategy.remember(np.arange(2), np.arange(2))
        assert strategy.memory.stale.any()
        if hits in (2, 7):  # scored now: both tracks are mature from the second hit on
            strategy.similarity(np.ones((2, 2), bool), np.arange(2))
            memory = strategy.memory
            assert not memory.stale.any()
            raw = memory.raw.astype(np.float64)
            gram = np.square(raw[:, :, None] - raw[:, None]).sum(-1)
            np.testing.assert_allclose(memory.within, np.tanh(gram / 2), rtol=1e-4,
                                       atol=1e-5)


def _ring_strategy(seed: int, tracks: int = 3, memory: int = 4) -> tuple[MultiShot, np.ndarray]:
    """A distance-set strategy whose ``tracks`` tracks are mature and fully scored, and a
    random number generator for the next frames."""
    torch.manual_seed(seed)
    head = MSDoASHead(HeadArch(feature_dim=6, contrast="distance_sets", memory=memory,
                               evidence_hidden=4, coherence_hidden=4)).eval()
    strategy = MultiShot(head, memory=memory)
    rng = np.random.default_rng(seed)
    strategy.begin_frame(rng.normal(size=(tracks, 6)).astype(np.float32))
    strategy.born(np.arange(tracks))
    for _ in range(memory + 2):
        strategy.begin_frame(rng.normal(size=(tracks, 6)).astype(np.float32))
        strategy.remember(np.arange(tracks), np.arange(tracks))
    strategy.similarity(np.ones((tracks, tracks), bool), np.arange(tracks))
    return strategy, rng


def _ring_tanh_gram(memory) -> np.ndarray:
    raw = memory.raw.astype(np.float64)
    return np.tanh(np.square(raw[:, :, None] - raw[:, None]).sum(-1) / 2)


def test_a_scored_hit_writes_its_ring_row_from_the_pair_distances():
    """A hit whose pair was scored this frame takes its new slot's ring distances from the
    pair's own distances: nothing is left stale, and they equal the ring's."""
    strategy, rng = _ring_strategy(5)
    strategy.begin_frame(rng.normal(size=(3, 6)).astype(np.float32))
    feasible = np.zeros((3, 3), bool)
    feasible[[0, 1, 1, 2], [2, 0, 1, 1]] = True
    strategy.similarity(feasible, np.arange(3))
    assert not strategy.memory.stale.any()
    strategy.remember(np.array([0, 1, 2]), np.array([2, 0, 1]))  # each a scored pair
    memory = strategy.memory
    assert not memory.stale.any()
    np.testing.assert_allclose(memory.within, _ring_tanh_gram(memory), rtol=1e-4, atol=1e-5)
    strategy.begin_frame(rng.normal(size=(3, 6)).astype(np.float32))
    strategy.remember(np.array([0]), np.array([1]))  # not scored: marked stale
    assert strategy.memory.stale.sum() == 1 and strategy.memory.stale[0].any()


def test_ring_track_terms_are_those_of_the_history_coherence_in_slot_order():
    """The coherence branch's track terms kept per ring slot equal the element layer's
    terms of the training inputs' history coherence of the same features read most recent
    first (the ring is a rotation of the history)."""
    strategy, _ = _ring_strategy(6, memory=5)
    memory = strategy.memory
    assert memory.agent_fresh.all()
    branch = strategy.scorer.distances.coherence
    raw = memory.raw.astype(np.float64)
    for row in range(3):
        recent_first = (memory.newest[row] - np.arange(5)) % 5  # slots, newest first
        ring = raw[row, recent_first]
        squared = np.square(ring[:, None] - ring[None]).sum(-1)
        want = branch.track_part(
            history_coherence_from_squared(squared[None]).astype(np.float32))[0]
        np.testing.assert_allclose(memory.coherence[row, recent_first], want, rtol=1e-4,
                                   atol=1e-5)
