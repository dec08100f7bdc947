"""Property tests: every tracklet of every formulation satisfies its equation."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
import pandas as pd
import pytest

from msdoas.tracklets import (FORMULATIONS, TrackletError, TrackletSettings, build_index,
                              build_set, generate, read_tracklets, to_table, write_tracklets)

SETTINGS = TrackletSettings(T=15, F=16, S=3, N=4,
                            sizes=(("test", 1000), ("train", 3000), ("val", 1000)))


def make_world(seed: int = 0, sequences: int = 4, people: int = 9, min_len: int = 20,
               max_len: int = 70, drop: float = 0.03) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Crops of people seen over runs of frames with a few missing frames, and a split."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(sequences):
        seq = f"S{s}"
        for ident in range(1, people + 1):
            start = int(rng.integers(1, 40))
            frames = np.arange(start, start + int(rng.integers(min_len, max_len)))
            frames = frames[rng.random(len(frames)) >= drop]
            rows += [(seq, int(f), ident) for f in frames]
    crops = pd.DataFrame(rows, columns=["seq", "frame", "id"])
    crops = crops.sort_values(["seq", "frame", "id"]).reset_index(drop=True)
    crops["crop_index"] = crops.groupby("seq").cumcount().astype(np.int64)
    identities = crops[["seq", "id"]].drop_duplicates().reset_index(drop=True)
    identities["split"] = np.array(["train", "train", "val", "test"])[
        np.arange(len(identities)) % 4]
    return crops, identities


@pytest.fixture(scope="module")
def world():
    return make_world()


def _matrices(table: pd.DataFrame):
    seq = np.stack(table["seq"].to_numpy())
    ident = np.stack(table["id"].to_numpy())
    frame = np.stack(table["frame"].to_numpy()).astype(np.int64)
    crop = np.stack(table["crop_index"].to_numpy())
    key = np.char.add(np.char.add(seq.astype(str), ":"), ident.astype(str))
    return seq, ident, frame, crop, key


def _mode(row: np.ndarray) -> str:
    values, counts = np.unique(row, return_counts=True)
    return values[np.argmax(counts)]


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("split", ["train", "val", "test"])
def test_every_tracklet_satisfies_its_formulation(world, formulation, split):
    crops, identities = world
    T, F, S, N = SETTINGS.T, SETTINGS.F, SETTINGS.S, SETTINGS.N
    index = build_index(crops, identities, split)
    size = SETTINGS.size(split)
    arrays = generate(index, formulation, size, SETTINGS, np.random.default_rng(formulation))
    table = to_table(index, arrays).to_pandas()
    seq, ident, frame, crop, key = _matrices(table)
    label = table["label"].to_numpy()
    assert seq.shape == (size, T + 1)
    # Balanced, shuffled (both labels among the first rows).
    assert (label == 1).sum() == (label == 0).sum() == size // 2
    assert 0 < label[:50].sum() < 50
    # References: (seq, crop_index) is the crop whose frame and id the row carries.
    lookup = crops.set_index(["seq", "crop_index"])
    ref = lookup.loc[list(zip(seq.ravel(), crop.ravel()))]
    assert (ref["frame"].to_numpy() == frame.ravel()).all()
    assert (ref["id"].to_numpy() == ident.ravel()).all()
    # No identity from another split.
    allowed = set(identities.loc[identities["split"] == split, ["seq", "id"]]
                  .astype(str).agg(":".join, axis=1))
    assert set(key.ravel()) <= allowed
    positives = label == 1
    for r in range(size):
        agent = _mode(key[r, 1:])
        # The label is the mode rule.
        assert label[r] == int(key[r, 0] == agent)
        agent_slots = np.flatnonzero(key[r] == agent)
        if not positives[r]:
            agent_slots = agent_slots[agent_slots > 0]
        intruders = int((key[r, 1:] != agent).sum())
        assert table["intruders"].iloc[r] == intruders
        if formulation in (4, 5):
            assert 1 <= intruders <= N
        else:
            assert intruders == 0
        # The agent's own elements: one sequence, most recent first, steps within F.
        assert len(set(seq[r, agent_slots])) == 1
        f = frame[r, agent_slots]
        slot_gap = np.diff(agent_slots)
        frame_gap = -np.diff(f)
        assert (frame_gap >= slot_gap).all(), "frames must fall, by at least one per slot"
        if formulation in (1, 4):
            assert (frame_gap == slot_gap).all(), "consecutive frames"
        elif formulation == 2:
            expected = slot_gap.copy()
            if positives[r] and agent_slots[0] == 0 and agent_slots[1] == 1:
                assert 1 <= frame_gap[0] <= F
                expected[0] = frame_gap[0]
            assert (frame_gap[1:] == expected[1:]).all() if len(expected) > 1 else True
        else:  # III, V: at most S steps of at most F frames each
            steps = int(table["steps"].iloc[r])
            assert 1 <= steps <= S
            assert (frame_gap <= slot_gap * F).all()
            adjacent = slot_gap == 1
            assert ((frame_gap[adjacent] > 1).sum()) <= steps
            if formulation == 3:
                assert (frame_gap > 1).sum() == steps
        if formulation in (1, 2):
            assert table["steps"].iloc[r] == (0 if formulation == 1 else
                                              int(positives[r] and frame_gap[0] > 1))
    # Negatives: x0 is never the agent; cross-sequence x0 happen; in IV/V some x0 share an
    # identity with one of their intruders.
    neg = np.flatnonzero(~positives)
    assert (seq[neg, 0] != seq[neg, 1]).any()
    if formulation in (4, 5):
        shares = [key[r, 0] in set(key[r, 1:]) for r in neg]
        assert 0.2 < np.mean(shares) < 0.8


def test_sets_are_deterministic_and_named(world, tmp_path):
    crops, identities = world
    a = build_set("TR4", crops, identities, SETTINGS, seed=1)
    b = build_set("TR4", crops, identities, SETTINGS, seed=1)
    c = build_set("TR4", crops, identities, SETTINGS, seed=2)
    assert a.equals(b) and not a.equals(c)
    assert not build_set("TR5", crops, identities, SETTINGS, seed=1).equals(a)
    write_tracklets(tmp_path / "TR4.parquet", a)
    back = read_tracklets(tmp_path / "TR4.parquet")
    assert list(back.columns) == ["label", "seq", "crop_index", "frame", "id", "intruders",
                                  "steps", "gap0"]
    assert len(back["frame"].iloc[0]) == SETTINGS.T + 1
    with pytest.raises(ValueError, match="set names"):
        build_set("TX1", crops, identities, SETTINGS, seed=1)


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_short_sequences_fail_loudly(formulation):
    crops, identities = make_world(min_len=8, max_len=12, drop=0.0)
    index = build_index(crops, identities, "train")
    with pytest.raises(TrackletError, match=r"runs of 1[56] crops.*longest run.*is 1[01]"):
        generate(index, formulation, 100, SETTINGS, np.random.default_rng(0))


def test_a_single_identity_cannot_give_negatives():
    crops, identities = make_world(sequences=1, people=1, min_len=60, max_len=61, drop=0.0)
    identities["split"] = "train"
    index = build_index(crops, identities, "train")
    with pytest.raises(TrackletError, match="at least two identities"):
        generate(index, 1, 100, SETTINGS, np.random.default_rng(0))


def test_empty_split_is_named(world):
    crops, identities = world
    with pytest.raises(TrackletError, match="no 'val' identities"):
        build_index(crops, identities.assign(split="train"), "val")


@pytest.mark.parametrize("slots, width, table", [(15, 4, True), (15, 3, True), (40, 6, False)])
def test_distinct_slots_are_uniform_subsets_of_the_asked_size(slots, width, table, monkeypatch):
    from msdoas import tracklets
    if not table:  # C(40, 6) rows is above the table limit: the redraw path
        assert tracklets.comb(slots, width) > tracklets._SUBSET_TABLE_LIMIT
    rng = np.random.default_rng(0)
    counts = rng.integers(1, width + 1, size=30000)
    chosen = tracklets._distinct_slots(rng, slots, counts, width)
    assert chosen.shape == (width, len(counts))
    used = chosen < slots
    np.testing.assert_array_equal(used.sum(axis=0), counts)
    # Sorted down each column, so distinct; the sentinel only after the used slots.
    assert (np.diff(chosen, axis=0) > 0)[used[1:]].all()
    # Every slot is about equally likely within each size (uniform subsets): no slot's
    # count is more than 5 standard deviations (Poisson) off the mean.
    for size in range(1, width + 1):
        picked = chosen[:, counts == size]
        per_slot = np.bincount(picked[picked < slots], minlength=slots)
        assert np.abs(per_slot - per_slot.mean()).max() < 5 * np.sqrt(per_slot.mean())


def test_runs_without_steps_are_drawn_from_every_possible_run(world):
    crops, identities = world
    index = build_index(crops, identities, "train")
    arrays = generate(index, 1, 3000, SETTINGS, np.random.default_rng(0))
    starts = arrays.positions[arrays.label == 1, 0]
    possible = np.flatnonzero(index.back_run >= SETTINGS.T + 1)
    assert set(starts) <= set(possible)
    assert len(set(starts)) > 0.6 * len(possible)


def test_the_label_check_catches_a_broken_tracklet(world):
    from msdoas.tracklets import _check_labels
    crops, identities = world
    index = build_index(crops, identities, "train")
    arrays = generate(index, 4, 200, SETTINGS, np.random.default_rng(0))
    agent_of_row = [np.bincount(index.rank[row[1:]]).argmax() for row in arrays.positions]
    agent = np.asarray(agent_of_row, np.int32)
    is_positive = arrays.label == 1
    T = SETTINGS.T
    cells = np.flatnonzero((index.rank[arrays.positions] != agent[:, None]).ravel())
    cells = cells[cells % (T + 1) != 0]  # the intruders: non-agent elements of x1..xT
    _check_labels(index, arrays.positions, agent, is_positive, cells, T)  # a correct set
    broken = arrays.positions.copy()
    first_negative = int(np.flatnonzero(~is_positive)[0])
    broken[first_negative, 0] = broken[first_negative, 1]  # x0 := the agent, label still 0
    with pytest.raises(AssertionError, match="mode rule"):
        _check_labels(index, broken, agent, is_positive, cells, T)
    row = arrays.positions[first_negative]
    agent_column = 1 + int(np.flatnonzero(index.rank[row[1:]] == agent[first_negative])[0])
    with pytest.raises(AssertionError, match="mode rule"):  # an "intruder" that is the agent
        _check_labels(index, arrays.positions, agent, is_positive,
                      np.r_[cells, first_negative * (T + 1) + agent_column], T)


def test_settings_from_config_sort_the_sizes_and_refuse_unknown_keys():
    from msdoas.errors import ConfigError
    settings = TrackletSettings.from_config({"T": 15, "sizes": {"val": 1, "train": 3,
                                                                "test": 2}})
    assert settings.sizes == (("test", 2), ("train", 3), ("val", 1)) and settings.size("val") == 1
    with pytest.raises(ConfigError, match=r"TrackletSettings: unknown settings \['M'\]"):
        TrackletSettings.from_config({"M": 3})


def test_the_stage_builds_and_summarises_sets_from_crops_files(world, tmp_path):
    from msdoas.crops import write_crops
    from msdoas.tracklets import make_tracklet_set, summarise_sets
    crops, identities = world
    paths = []
    for seq, part in crops.groupby("seq"):
        meta = pd.DataFrame({"seq": seq, "frame": part["frame"].to_numpy(np.int32),
                             "id": part["id"].to_numpy(np.int32), "x": 1.0, "y": 1.0,
                             "w": 10.0, "h": 20.0,
                             "visibility": np.ones(len(part), np.float32)})
        paths.append(tmp_path / f"{seq}.parquet")
        write_crops(paths[-1], meta, np.zeros((len(part), 128, 64, 3), np.uint8))
    split = tmp_path / "split.parquet"
    identities.to_parquet(split, index=False)
    settings = TrackletSettings(T=15, F=16, S=3, N=4,
                                sizes=(("test", 200), ("train", 300), ("val", 100)))
    outs = []
    for name in ("TR4", "VAL2"):
        outs.append(tmp_path / f"{name}.parquet")
        table = make_tracklet_set(name, paths, split, outs[-1], settings, seed=1)
        assert table.equals(build_set(name, crops, identities, settings, seed=1))
        assert read_tracklets(outs[-1]).equals(table.to_pandas())
    summary = summarise_sets(outs, tmp_path / "summary.csv", settings)
    assert summary["set"].tolist() == ["TR4", "VAL2"]
    assert summary["tracklets"].tolist() == [300, 100]
    assert (summary["positives"] == summary["negatives"]).all()
    assert pd.read_csv(tmp_path / "summary.csv").shape == summary.shape


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31), formulation=st.sampled_from([4, 5]),
       people=st.integers(3, 9), min_len=st.integers(16, 22))
def test_a_negatives_query_is_never_a_crop_of_its_own_history(seed, formulation, people,
                                                             min_len):
    """x0 of a negative drawn from an intruder's identity is a *different* crop of that
    person, and no intruder is drawn as the very crop a negative asks about, even in small
    worlds where identities have few crops (the generator redraws until it is not)."""
    crops, identities = make_world(seed % 1000, sequences=3, people=people, min_len=min_len,
                                   max_len=min_len + 10)
    index = build_index(crops, identities, "train")
    arrays = generate(index, formulation, 400, SETTINGS, np.random.default_rng(seed))
    negatives = arrays.positions[arrays.label == 0]
    assert not (negatives[:, 1:] == negatives[:, :1]).any(axis=1).any()


def test_negatives_still_ask_about_their_intruders_as_often_as_set(world):
    """The redraws keep x0_from_intruder's share: about half the IV negatives (0.5, plus
    the random other identities that happen to be an intruder's)."""
    crops, identities = world
    index = build_index(crops, identities, "train")
    arrays = generate(index, 4, 3000, SETTINGS, np.random.default_rng(3))
    ranks = index.rank[arrays.positions[arrays.label == 0]]
    asks_intruder = (ranks[:, 1:] == ranks[:, :1]).any(axis=1)
    assert 0.45 < asks_intruder.mean() < 0.75
