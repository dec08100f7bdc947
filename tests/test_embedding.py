"""The VGG11 embedding: Table 1 shapes, the N2M loss, pairs, training, bf16, model files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from msdoas import mot
from msdoas.crops import extract_crops
from msdoas.doas import single_shot_doas, single_shot_doas_matrix
from msdoas.embedding import (CropSet, EmbeddingArch, InferenceSettings, TrainSettings,
                              VGG11Embedding, compile_available, embed, embed_with_settings,
                              fixed_val_pairs, flops_per_crop, inference_forward,
                              layer_shapes, load_model, n2m_loss, pair_scores, sample_pairs,
                              save_model, train_embedding)
from msdoas.errors import ConfigError
from msdoas.roc import max_accuracy
from msdoas.modelio import ModelFileError, use_bf16

TABLE_1 = [  # (layer, output rows x cols x filters) from the paper, as (C, H, W) here
    ("Conv-1-1", (64, 128, 64)), ("Pool-1", (64, 64, 32)), ("Conv-2-1", (128, 64, 32)),
    ("Pool-2", (128, 32, 16)), ("Conv-3-1", (256, 32, 16)), ("Conv-3-2", (256, 32, 16)),
    ("Pool-3", (256, 16, 8)), ("Conv-4-1", (512, 16, 8)), ("Conv-4-2", (512, 16, 8)),
    ("Pool-4", (512, 8, 4)), ("Conv-5-1", (512, 8, 4)), ("Conv-5-2", (512, 8, 4)),
    ("Pool-5", (512, 4, 2)), ("FC-6", (4096,)), ("FC-7", (4096,)), ("FC-8", (1000,)),
]


def test_paper_size_net_matches_table_1():
    model = VGG11Embedding(EmbeddingArch(width=1.0, fc=4096, batch_norm=False))
    assert layer_shapes(model) == TABLE_1
    convs = [m for m in model.features if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 8 and all(c.kernel_size == (3, 3) for c in convs)
    assert sum(isinstance(m, torch.nn.ReLU) for m in model.features) == 8
    assert 2.4e9 < flops_per_crop(model.arch) < 2.6e9  # the 2.5 GFLOP per crop


def test_scaled_net_keeps_the_layout():
    model = VGG11Embedding(EmbeddingArch(width=0.125, fc=256, batch_norm=True))
    shapes = layer_shapes(model)
    assert [name for name, _ in shapes] == [name for name, _ in TABLE_1]
    assert shapes[0][1] == (8, 128, 64) and shapes[-1][1] == (1000,)


@pytest.mark.parametrize("b, positive, negative", [
    ((1.0, 0.0), math.tanh(0.5) - 0.3, 0.7 - math.tanh(0.5)),  # d = 1
    ((0.1, 0.0), 0.0, 0.7 - math.tanh(0.005)),  # close: positives pay nothing
    ((3.0, 0.0), math.tanh(4.5) - 0.3, 0.0),  # far: negatives pay nothing
    ((0.0, 0.0), 0.0, 0.7),  # identical
])
def test_n2m_loss_hand_computed(b, positive, negative):
    a = torch.zeros(1, 2)
    b = torch.tensor([b])
    assert float(n2m_loss(a, b, torch.tensor([1]))) == pytest.approx(positive, abs=1e-6)
    assert float(n2m_loss(a, b, torch.tensor([0]))) == pytest.approx(negative, abs=1e-6)
    both = n2m_loss(torch.cat([a, a]), torch.cat([b, b]), torch.tensor([1, 0]))
    assert float(both) == pytest.approx((positive + negative) / 2, abs=1e-6)


def test_single_shot_doas():
    a = np.zeros((3, 4), np.float32)
    b = np.array([[0, 0, 0, 0], [1, 0, 0, 0], [2, 0, 0, 0]], np.float32)
    s = single_shot_doas(a, b)
    assert s[0] == pytest.approx(1.0)
    assert s[1] == pytest.approx(1 - math.tanh(0.5))
    assert s[0] > s[1] > s[2] > 0
    # The all-pairs form by one matrix product agrees with the broadcast definition.
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 16)) / 4, rng.normal(size=(7, 16)) / 4
    np.testing.assert_allclose(single_shot_doas_matrix(x, y),
                               single_shot_doas(x[:, None], y[None]), atol=1e-5)


def test_sample_pairs_respect_identity_and_frame_gap():
    rng = np.random.default_rng(0)
    identity = np.repeat(np.arange(6), 40)
    frame = np.tile(np.arange(1, 81, 2), 6)  # every other frame
    crops = CropSet(pixels=np.zeros((len(identity), 1), np.uint8), identity=identity,
                    frame=frame)
    anchor, positive, negative = sample_pairs(crops, 5000, 16, rng)
    assert (identity[anchor] == identity[positive]).all()
    assert (anchor != positive).all()
    assert (np.abs(frame[anchor] - frame[positive]) <= 16).all()
    assert np.abs(frame[anchor] - frame[positive]).max() == 16
    assert (identity[anchor] != identity[negative]).all()
    again = sample_pairs(crops, 5000, 16, np.random.default_rng(0))
    assert all((x == y).all() for x, y in zip((anchor, positive, negative), again))
    with pytest.raises(ValueError, match="no positive pairs"):
        sample_pairs(CropSet(crops.pixels[:2], np.array([0, 1]), np.array([1, 1])), 4, 16, rng)


TINY = TrainSettings(width=0.0625, fc=64, batch_norm=True, epochs=3, anchors_per_epoch=640,
                     batch_size=32, lr=0.003, val_pairs=400)


@pytest.fixture(scope="module")
def tiny_sets(small_synth):
    """Train/val crop sets from the small synthetic train sequence, split by identity."""
    root, _, plans, _ = small_synth
    seq = mot.load_sequence(root / "train" / f"{plans[0].name}-FRCNN")
    meta, pixels = extract_crops(seq, [1], 0.3, progress=False)
    ids = meta["id"].to_numpy()
    val_ids = np.unique(ids)[::4]
    is_val = np.isin(ids, val_ids)
    make = lambda m: CropSet(pixels[m], ids[m].astype(np.int64), meta["frame"].to_numpy()[m])
    return make(~is_val), make(is_val)


@pytest.fixture(scope="module")
def tiny_model(tiny_sets):
    train, val = tiny_sets
    torch.set_num_threads(2)
    return train_embedding(train, val, TINY, seed=0, device=torch.device("cpu"),
                           progress=False)


def test_short_training_lowers_the_loss_and_beats_chance(tiny_sets, tiny_model):
    train, val = tiny_sets
    model, history = tiny_model
    assert list(history.columns) == ["epoch", "train_loss", "val_loss", "val_accuracy",
                                     "val_threshold", "seconds"]
    assert history["train_loss"].iloc[-1] < history["train_loss"].iloc[0]
    first, second, same = fixed_val_pairs(val, 400, 16, seed=0)
    # Scored as the training's model selection scores them (bf16 where native).
    bf16 = use_bf16(TINY.bf16, torch.device("cpu"))
    trained = pair_scores(model, val, (first, second), torch.device("cpu"), bf16=bf16)
    untrained = pair_scores(VGG11Embedding(TINY.arch), val, (first, second),
                            torch.device("cpu"))
    trained_accuracy, _ = max_accuracy(trained, same)
    assert trained_accuracy > 0.7
    assert trained_accuracy > max_accuracy(untrained, same)[0]
    assert trained_accuracy == pytest.approx(history["val_accuracy"].max())


def test_training_is_deterministic_under_a_seed(tiny_sets, tiny_model):
    train, val = tiny_sets
    settings = TrainSettings(**{**TINY.__dict__, "epochs": 1, "anchors_per_epoch": 96})
    runs = [train_embedding(train, val, settings, seed=3, device=torch.device("cpu"),
                            progress=False) for _ in range(2)]
    a, b = (r[0].state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert runs[0][1]["train_loss"].equals(runs[1][1]["train_loss"])


def test_bf16_features_agree_with_fp32(tiny_sets):
    """On the default architecture, briefly trained (BN statistics and weights realistic)."""
    train, val = tiny_sets
    default = TrainSettings()
    settings = TrainSettings(**{**default.__dict__, "epochs": 2, "anchors_per_epoch": 640,
                                "lr": 3e-3, "batch_size": 32, "val_pairs": 64})
    model, _ = train_embedding(train, val, settings, seed=0, device=torch.device("cpu"),
                               progress=False)
    pixels = val.pixels[:128]
    fp32 = embed(model, pixels, torch.device("cpu"))
    bf16 = embed(model, pixels, torch.device("cpu"), bf16=True)
    relative = np.linalg.norm(bf16 - fp32) / np.linalg.norm(fp32)
    per_crop = np.linalg.norm(bf16 - fp32, axis=1) / np.linalg.norm(fp32, axis=1)
    assert relative < 1e-2, (relative, per_crop.max())
    assert np.median(per_crop) < 1e-2
    if not compile_available(torch.device("cpu")):
        pytest.skip("no C++ compiler on PATH: torch.compile cannot build CPU kernels here")
    # Compiled (BatchNorm folded, frozen weights): fp32 equals eager up to rounding, bf16 as
    # close as eager bf16; 128 crops in batches of 48 exercise the padded last batch.
    compiled = embed(model, pixels, torch.device("cpu"), batch=48, compiled=True)
    assert np.linalg.norm(compiled - fp32) / np.linalg.norm(fp32) < 1e-4
    forward = inference_forward(model, True, True, 48, torch.device("cpu"))
    images = torch.from_numpy(pixels[:40]).permute(0, 3, 1, 2)
    with torch.inference_mode():
        first, again = forward(images).numpy(), forward(images).numpy()
    np.testing.assert_array_equal(first, again)  # the same kernels give the same features
    assert np.linalg.norm(first - fp32[:40]) / np.linalg.norm(fp32[:40]) < 1e-2


def test_model_file_round_trip_and_clear_errors(tiny_model, tmp_path):
    model = tiny_model[0]
    path = tmp_path / "model.pt"
    save_model(path, model)
    loaded = load_model(path, torch.device("cpu"), expected=TINY.arch)
    x = torch.randint(0, 255, (4, 3, 128, 64), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.equal(model(x), loaded(x))
    with pytest.raises(ModelFileError, match="config asks for"):
        load_model(path, torch.device("cpu"), expected=EmbeddingArch(0.25, 64, True))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model(corrupt, torch.device("cpu"))
    code = tmp_path / "code.pt"
    torch.save({"format": "msdoas-embedding/1", "arch": np.dtype("float32")}, code)
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model(code, torch.device("cpu"))  # weights_only refuses arbitrary objects
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "none.pt", torch.device("cpu"))


def test_inference_settings_are_apart_from_the_training_ones(tiny_model, tiny_sets):
    """compile and inference_batch only compute features: they are InferenceSettings, not
    TrainSettings (so a change reruns the features, not the training)."""
    train_only = {f.name for f in dataclasses.fields(TrainSettings)}
    inference = {f.name for f in dataclasses.fields(InferenceSettings)}
    assert {"compile", "inference_batch"} <= inference and not {"compile",
                                                                  "inference_batch"} & train_only
    assert inference - {"compile", "inference_batch"} <= train_only  # arch and bf16 shared
    with pytest.raises(ConfigError, match=r"TrainSettings: unknown settings \['compile'\]"):
        TrainSettings.from_config({"compile": "auto"})
    settings = InferenceSettings(width=TINY.width, fc=TINY.fc, batch_norm=TINY.batch_norm,
                                 bf16=False, compile=False, inference_batch=48)
    assert settings.arch == TINY.arch
    pixels = tiny_sets[1].pixels[:100]
    features, bf16, compiled = embed_with_settings(tiny_model[0], pixels, torch.device("cpu"),
                                                   settings)
    assert (bf16, compiled) == (False, False) and features.shape == (100, 1000)
    np.testing.assert_allclose(features, embed(tiny_model[0], pixels, torch.device("cpu")),
                               rtol=1e-4, atol=1e-5)


def test_compile_auto_compiles_only_where_it_can_and_pays(monkeypatch):
    from msdoas import embedding
    cpu = torch.device("cpu")
    default = TrainSettings().arch
    paper = EmbeddingArch(width=1.0, fc=4096, batch_norm=False)
    monkeypatch.setattr(embedding, "compile_available", lambda device: True)
    assert not embedding.use_compile("auto", cpu, 100_000, default)  # 4 TFLOP: not worth it
    assert not embedding.use_compile("auto", cpu, 1_000, paper)
    assert embedding.use_compile("auto", cpu, 10_000, paper)
    assert embedding.use_compile(True, cpu, 1, default)
    monkeypatch.setattr(embedding, "compile_available", lambda device: False)
    assert not embedding.use_compile("auto", cpu, 10_000, paper)
    assert not embedding.use_compile(False, cpu, 10_000, paper)


def test_normalise_is_the_documented_map_and_leaves_its_input_alone():
    images = torch.randint(0, 256, (2, 3, 4, 5), dtype=torch.uint8)
    want = (images.double() / 255 - 0.45) * 4
    torch.testing.assert_close(VGG11Embedding.normalise(images).double(), want, rtol=0, atol=1e-6)
    floats = images.float() / 255
    kept = floats.clone()
    torch.testing.assert_close(VGG11Embedding.normalise(floats).double(), want, rtol=0, atol=1e-6)
    torch.testing.assert_close(floats, kept)  # in place only on its own new tensor


@pytest.mark.parametrize("preset, expected", [(None, "unset"), ("1", "1"), ("0", "0")])
def test_importing_msdoas_leaves_huge_page_tensors_to_the_user(preset, expected):
    """Huge-page tensors slow the pipeline's short jobs (bench/hugepages.py): importing
    msdoas neither turns them on nor overrides the user's choice."""
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "THP_MEM_ALLOC_ENABLE"}
    if preset is not None:
        env["THP_MEM_ALLOC_ENABLE"] = preset
    out = subprocess.run([sys.executable, "-c", "import os, msdoas, msdoas.embedding; "
                          "print(os.environ.get('THP_MEM_ALLOC_ENABLE', 'unset'))"],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
