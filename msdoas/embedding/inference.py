"""Batched feature extraction with the trained embedding: the bf16 / torch.compile policy,
the forward pass it runs, and the stage entry :func:`embed_sequence`.

Parquet schema of ``results/features/<seq>.parquet`` (one row per crop, same order as
``results/crops/<seq>.parquet``): the crop columns without pixels (seq, frame, id, x, y, w,
h, visibility), ``crop_index`` (int64, row in the crops file), ``split`` (string: train, val
or test) and ``feature`` (fixed_size_list<float32>[1000]).
"""

from __future__ import annotations

import copy
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from msdoas.embedding.net import (EmbeddingArch, VGG11Embedding, _NetSettings, _to_tensor,
                                  flops_per_crop, load_model)
from msdoas.errors import MsdoasError
from msdoas.features import FEATURE_DIM
from msdoas.modelio import use_bf16

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InferenceSettings(_NetSettings):
    """What feature extraction reads of the ``embedding`` section (stage ``embed``)."""

    bf16: str | bool = "auto"
    compile: str | bool = "auto"
    inference_batch: int = 256


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise MsdoasError("device: cuda was asked for, but no CUDA device is available "
                          "(set device: auto or cpu)")
    return torch.device(name)


def compile_available(device: torch.device) -> bool:
    """Whether torch.compile can build kernels here: a C++ compiler for the CPU, Triton for
    CUDA."""
    if device.type == "cuda":
        import importlib.util
        return importlib.util.find_spec("triton") is not None
    return any(shutil.which(name) for name in (os.environ.get("CXX", ""), "g++", "c++",
                                               "clang++") if name)


COMPILE_WORTH_FLOPS = 10e12  # a job's forward FLOPs from which ``compile: auto`` compiles


def use_compile(setting: str | bool, device: torch.device, crops: int,
                arch: EmbeddingArch) -> bool:
    """``compile: auto`` compiles where :func:`compile_available` says it can and the job is
    large enough to repay compiling (seconds with a warm cache, tens without): from
    :data:`COMPILE_WORTH_FLOPS` of forward work, about a minute of eager bf16 on two CPU
    cores. The default net's jobs stay below it (42 MFLOP a crop), paper-size ones pass it
    from about 4,000 crops (2.5 GFLOP a crop), where compiling gives 1.1-1.7x."""
    if setting == "auto":
        return compile_available(device) and crops * flops_per_crop(arch) >= COMPILE_WORTH_FLOPS
    return bool(setting)


def inference_forward(model: VGG11Embedding, bf16: bool, compiled: bool, batch: int,
                       device: torch.device) -> Callable[[torch.Tensor], torch.Tensor]:
    """The forward pass ``embed`` calls on each batch.

    Compiled: the conv part goes through torch.compile (inductor) with frozen weights, so
    BatchNorm folds into the convolutions, ReLU fuses into them and the weights are packed
    once for the CPU's matrix units (AMX / AVX512-bf16); weights are cast to bf16 once
    instead of by autocast on every call. Batches are padded to ``batch`` so one kernel set
    serves them all. With bf16 the FC head runs in bf16 too: compiling is for large nets,
    whose FC-6/7 (4096 x 4096) are most of the weights and, in fp32, a sixth of the time
    (features move by ~0.4%); eager keeps it in fp32, as in training.
    """
    if not compiled:
        def eager(images: torch.Tensor) -> torch.Tensor:
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                return model(images)
        return eager
    dtype = torch.bfloat16 if bf16 else torch.float32
    cast = copy.deepcopy(model).eval().to(dtype=dtype, memory_format=torch.channels_last)

    def conv_part(images: torch.Tensor) -> torch.Tensor:
        # In the graph, the uint8 -> normalised -> dtype steps fuse into one pass (0.7 ms
        # for 256 crops, against 4.5 ms eager).
        x = model.normalise(images).to(dtype).contiguous(memory_format=torch.channels_last)
        return cast.features(x)

    conv = torch.compile(conv_part, dynamic=False, options={"freezing": True})

    def compiled_forward(images: torch.Tensor) -> torch.Tensor:
        count = len(images)
        if count < batch:
            pad = images.new_zeros((batch - count, *images.shape[1:]))
            images = torch.cat([images, pad])
        return cast.fc_layers(conv(images)[:count].flatten(1)).float()
    return compiled_forward


def embed_with_settings(model: VGG11Embedding, pixels: np.ndarray, device: torch.device,
                        settings: InferenceSettings, progress: bool = False
                        ) -> tuple[np.ndarray, bool, bool]:
    """:func:`embed` as the ``embedding`` section asks (bf16, compile, inference_batch);
    also returns whether bf16 and compilation were used."""
    bf16 = use_bf16(settings.bf16, device)
    compiled = use_compile(settings.compile, device, len(pixels), settings.arch)
    features = embed(model, pixels, device, settings.inference_batch, bf16=bf16,
                     progress=progress, compiled=compiled)
    return features, bf16, compiled


def embed(model: VGG11Embedding, pixels: np.ndarray, device: torch.device, batch: int = 256,
          bf16: bool = False, progress: bool = False, compiled: bool = False) -> np.ndarray:
    """Features of (n, 128, 64, 3) uint8 crops, in eval mode, batched.

    ``compiled``: see :func:`inference_forward` (torch.compile; worth its few seconds of
    compilation from a few thousand crops of the paper-size net on).
    """
    model.eval()
    out = np.empty((len(pixels), FEATURE_DIM), np.float32)
    if len(pixels) == 0:
        return out
    forward = inference_forward(model, bf16, compiled, min(batch, len(pixels)), device)
    with torch.inference_mode():
        for start in tqdm(range(0, len(pixels), batch), desc="embed", unit="batch",
                          disable=not progress, mininterval=2.0):
            images = _to_tensor(pixels[start:start + batch], device)
            images = images.contiguous(memory_format=torch.channels_last)
            out[start:start + len(images)] = forward(images).float().cpu().numpy()
    return out


def _split_labels(meta: pd.DataFrame, split: pd.DataFrame, where: str) -> np.ndarray:
    """The identity split of each crop (train, val or test)."""
    split_of = {(s, int(i)): sp for s, i, sp in zip(split["seq"], split["id"], split["split"])}
    labels = np.array([split_of.get((s, int(i)), "") for s, i in zip(meta["seq"], meta["id"])])
    if (labels == "").any():
        raise MsdoasError(f"{where}: identities missing from the identity split; rebuild "
                          "results/splits/identities.parquet")
    return labels


def embed_sequence(model_path: Path, crops_path: Path, split_path: Path, out: Path,
                   settings: InferenceSettings, device_name: str = "auto",
                   progress: bool = True) -> None:
    """Stage embed: the feature of every crop of one sequence, with its split label
    (``results/features/<seq>.parquet``, schema in :mod:`msdoas.features`)."""
    from msdoas.crops import read_crop_meta, read_crop_pixels
    from msdoas.features import write_features
    device = resolve_device(device_name)
    model = load_model(model_path, device, expected=settings.arch)
    meta = read_crop_meta(crops_path)
    labels = _split_labels(meta, pd.read_parquet(split_path), str(crops_path))
    features, bf16, compiled = embed_with_settings(model, read_crop_pixels(crops_path),
                                                   device, settings, progress=progress)
    write_features(out, meta, labels, features)
    log.info("%d features written to %s (bf16 %s, compiled %s)", len(meta), out, bf16,
             compiled)
