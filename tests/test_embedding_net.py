"""The embedding net (msdoas.embedding.net): Table 1 shapes, FLOPs, the input map, model
files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from embedding_data import TINY
from msdoas.embedding.net import (EmbeddingArch, VGG11Embedding, flops_per_crop, layer_shapes,
                                  load_model, save_model)
from msdoas.modelio import ModelFileError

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


def test_normalise_is_the_documented_map_and_leaves_its_input_alone():
    images = torch.randint(0, 256, (2, 3, 4, 5), dtype=torch.uint8)
    want = (images.double() / 255 - 0.45) * 4
    torch.testing.assert_close(VGG11Embedding.normalise(images).double(), want, rtol=0, atol=1e-6)
    floats = images.float() / 255
    kept = floats.clone()
    torch.testing.assert_close(VGG11Embedding.normalise(floats).double(), want, rtol=0, atol=1e-6)
    torch.testing.assert_close(floats, kept)  # in place only on its own new tensor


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
