"""Feature extraction (msdoas.embedding.inference): bf16 and compiled features against fp32,
the inference settings, the compile policy, huge pages left to the user."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from embedding_data import TINY
from msdoas.embedding.inference import (InferenceSettings, compile_available, embed,
                                        embed_with_settings, inference_forward)
from msdoas.embedding.net import EmbeddingArch
from msdoas.embedding.training import TrainSettings, train_embedding
from msdoas.errors import ConfigError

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
    from msdoas.embedding import inference
    cpu = torch.device("cpu")
    default = TrainSettings().arch
    paper = EmbeddingArch(width=1.0, fc=4096, batch_norm=False)
    monkeypatch.setattr(inference, "compile_available", lambda device: True)
    assert not inference.use_compile("auto", cpu, 100_000, default)  # 4 TFLOP: not worth it
    assert not inference.use_compile("auto", cpu, 1_000, paper)
    assert inference.use_compile("auto", cpu, 10_000, paper)
    assert inference.use_compile(True, cpu, 1, default)
    monkeypatch.setattr(inference, "compile_available", lambda device: False)
    assert not inference.use_compile("auto", cpu, 10_000, paper)
    assert not inference.use_compile(False, cpu, 10_000, paper)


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
    out = subprocess.run([sys.executable, "-c", "import os, msdoas, msdoas.embedding.inference; "
                          "print(os.environ.get('THP_MEM_ALLOC_ENABLE', 'unset'))"],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
