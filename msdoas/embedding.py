"""The VGG11-based appearance embedding (paper Table 1), Siamese training with the normalised
double-margin contrastive loss, batched feature extraction and the single-shot DoAS.

Architecture (input 128x64 RGB): conv3x3 64, pool, conv 128, pool, conv 256 x2, pool,
conv 512 x2, pool, conv 512 x2, pool, FC-6 4096, FC-7 4096, FC-8 1000 (no softmax), ReLU
after every hidden layer. ``width`` scales the conv channels and ``fc`` the FC-6/7 size so
the embedded default trains on two CPU cores; ``width=1, fc=4096`` is the paper's net.
``batch_norm`` adds BatchNorm after each conv (VGG11-BN), which trains from scratch far more
reliably than the plain VGG11 on a small dataset.

Parquet schema of ``results/features/<seq>.parquet`` (one row per crop, same order as
``results/crops/<seq>.parquet``): the crop columns without pixels (seq, frame, id, x, y, w,
h, visibility), ``crop_index`` (int64, row in the crops file), ``split`` (string: train, val
or test) and ``feature`` (fixed_size_list<float32>[1000]).
"""

from __future__ import annotations

import copy
import logging
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from msdoas.atomic import atomic_path
from msdoas.doas import single_shot_doas
from msdoas.errors import MsdoasError
from msdoas.roc import max_accuracy
from msdoas.features import FEATURE_DIM
from msdoas.modelio import load_module, save_checkpoint, use_bf16

from msdoas.config import StageSettings

log = logging.getLogger(__name__)

VGG11_PLAN: tuple[int | str, ...] = (64, "M", 128, "M", 256, 256, "M", 512, 512, "M", 512, 512,
                                     "M")
MODEL_FORMAT = "msdoas-embedding/1"
VAL_BATCH = 256  # crops per forward when scoring the val pairs (a speed knob, not a setting)


@dataclass(frozen=True)
class EmbeddingArch:
    width: float = 1.0
    fc: int = 4096
    batch_norm: bool = False

    def conv_channels(self) -> list[int]:
        return [max(4, int(round(c * self.width))) for c in VGG11_PLAN if c != "M"]


class VGG11Embedding(nn.Module):
    """uint8 (N, 3, 128, 64) or float images -> (N, 1000) features."""

    def __init__(self, arch: EmbeddingArch) -> None:
        super().__init__()
        self.arch = arch
        layers: list[nn.Module] = []
        channels = 3
        widths = iter(arch.conv_channels())
        for item in VGG11_PLAN:
            if item == "M":
                layers.append(nn.MaxPool2d(2, 2))
                continue
            out = next(widths)
            layers.append(nn.Conv2d(channels, out, 3, padding=1, bias=not arch.batch_norm))
            if arch.batch_norm:
                layers.append(nn.BatchNorm2d(out))
            layers.append(nn.ReLU(inplace=True))
            channels = out
        self.features = nn.Sequential(*layers)
        self.fc6 = nn.Linear(channels * 4 * 2, arch.fc)
        self.fc7 = nn.Linear(arch.fc, arch.fc)
        self.fc8 = nn.Linear(arch.fc, FEATURE_DIM)
        self.relu = nn.ReLU(inplace=True)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.Linear):
                nn.init.kaiming_uniform_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        # Small output weights: initial distances sit where tanh(d/2) is not saturated.
        nn.init.normal_(self.fc8.weight, std=0.3 / math.sqrt(arch.fc))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(self.normalise(images)))

    @staticmethod
    def normalise(images: torch.Tensor) -> torch.Tensor:
        """uint8 (or [0, 1] float) images -> the net's input, (x / 255 - 0.45) * 4.

        In place on the one new tensor: each out-of-place step of a 256-crop batch is a
        25 MB allocation and pass (11 -> 4.5 ms a batch), same values.
        """
        if images.dtype == torch.uint8:
            x = images.float()
            x.mul_(1.0 / 255.0)
            x.sub_(0.45)
        else:
            x = images - 0.45
        return x.mul_(4.0)

    def head(self, conv_output: torch.Tensor) -> torch.Tensor:
        """FC-6..FC-8 of the flattened conv output.

        Under bf16 autocast this head (~1-6% of the FLOPs) stays in fp32: it cuts the bf16
        feature error by a third.
        """
        with torch.autocast(conv_output.device.type, enabled=False):
            return self.fc_layers(conv_output.flatten(1).float())

    def fc_layers(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc8(self.relu(self.fc7(self.relu(self.fc6(x)))))


def layer_shapes(model: VGG11Embedding) -> list[tuple[str, tuple[int, ...]]]:
    """(layer, output shape C x H x W or features) for one 128x64 input, as in Table 1."""
    shapes = []
    x = torch.zeros(1, 3, 128, 64)
    conv, pool = 0, 0
    block_of = [1, 2, 3, 3, 4, 4, 5, 5]
    within = [1, 1, 1, 2, 1, 2, 1, 2]
    with torch.no_grad():
        for module in model.features:
            x = module(x)
            if isinstance(module, nn.Conv2d):
                shapes.append((f"Conv-{block_of[conv]}-{within[conv]}", tuple(x.shape[1:])))
                conv += 1
            elif isinstance(module, nn.MaxPool2d):
                pool += 1
                shapes.append((f"Pool-{pool}", tuple(x.shape[1:])))
        x = x.flatten(1)
        for name in ("fc6", "fc7", "fc8"):
            x = getattr(model, name)(x)
            shapes.append((f"FC-{name[2]}", tuple(x.shape[1:])))
    return shapes


def flops_per_crop(arch: EmbeddingArch) -> float:
    """Multiply-adds x 2 of one forward pass (convolutions and FC layers)."""
    total, h, w, c = 0.0, 128, 64, 3
    widths = iter(arch.conv_channels())
    for item in VGG11_PLAN:
        if item == "M":
            h, w = h // 2, w // 2
        else:
            out = next(widths)
            total += 2.0 * h * w * out * c * 9
            c = out
    total += 2.0 * (c * 8 * arch.fc + arch.fc * arch.fc + arch.fc * FEATURE_DIM)
    return total


# --------------------------------------------------------------------------- loss and DoAS


def n2m_loss(a: torch.Tensor, b: torch.Tensor, same: torch.Tensor, margin_pos: float = 0.3,
             margin_neg: float = 0.7) -> torch.Tensor:
    """Normalised double-margin contrastive loss (Gómez-Silva et al. 2017).

    d = squared Euclidean distance, d^ = tanh(d / 2); positives pay max(0, d^ - m+),
    negatives max(0, m- - d^); mean over the batch.
    """
    d = (a - b).pow(2).sum(dim=1)
    dn = torch.tanh(d / 2)
    same = same.to(dn.dtype)
    return (same * torch.relu(dn - margin_pos) + (1 - same) * torch.relu(margin_neg - dn)).mean()


# --------------------------------------------------------------------------- pairs


@dataclass(frozen=True)
class CropSet:
    """Crops of one split: pixels (n, 128, 64, 3) uint8, identity codes and frames."""

    pixels: np.ndarray
    identity: np.ndarray  # int64 code of (seq, id)
    frame: np.ndarray


def sample_pairs(crops: CropSet, anchors: int, max_gap: int, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(anchor, positive, negative) crop indices, one positive and one negative per anchor.

    A positive is another crop of the anchor's identity at most ``max_gap`` frames away;
    a negative is a crop of any other identity (any sequence). Anchors without a partner
    within the gap are never drawn.
    """
    key = crops.identity.astype(np.int64) * 10_000_000 + crops.frame.astype(np.int64)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    lo = np.searchsorted(sorted_key, sorted_key - max_gap, side="left")
    hi = np.searchsorted(sorted_key, sorted_key + max_gap, side="right")
    usable = np.flatnonzero(hi - lo >= 2)
    if len(usable) == 0 or len(np.unique(crops.identity)) < 2:
        raise ValueError("no positive pairs: every identity needs two crops within the frame "
                         "gap, and there must be two identities")
    pick = usable[rng.integers(len(usable), size=anchors)]
    span = hi[pick] - lo[pick] - 1
    partner = lo[pick] + np.floor(rng.random(anchors) * span).astype(np.int64)
    partner += partner >= pick  # skip the anchor itself
    anchor_idx, positive_idx = order[pick], order[partner]
    negative_idx = rng.integers(len(key), size=anchors)
    clash = crops.identity[negative_idx] == crops.identity[anchor_idx]
    while clash.any():
        negative_idx[clash] = rng.integers(len(key), size=int(clash.sum()))
        clash = crops.identity[negative_idx] == crops.identity[anchor_idx]
    return anchor_idx, positive_idx, negative_idx


# --------------------------------------------------------------------------- training


@dataclass(frozen=True)
class _NetSettings(StageSettings):
    """The net's shape, which both training and feature extraction read."""

    width: float = 0.125
    fc: int = 256
    batch_norm: bool = True

    @property
    def arch(self) -> EmbeddingArch:
        return EmbeddingArch(width=self.width, fc=self.fc, batch_norm=self.batch_norm)


@dataclass(frozen=True)
class TrainSettings(_NetSettings):
    """The ``embedding`` section without its inference keys (stage ``train-embedding``)."""

    epochs: int = 4
    anchors_per_epoch: int = 4000
    batch_size: int = 64
    lr: float = 0.001
    weight_decay: float = 0.0005
    max_frame_gap: int = 16
    margins: tuple[float, float] = (0.3, 0.7)
    augment: bool = True
    val_pairs: int = 2000
    bf16: str | bool = "auto"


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


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


def _to_tensor(pixels: np.ndarray, device: torch.device) -> torch.Tensor:
    """(n, 128, 64, 3) uint8 -> (n, 3, 128, 64) uint8 in channels_last memory."""
    tensor = torch.from_numpy(np.ascontiguousarray(pixels)).to(device)
    return tensor.permute(0, 3, 1, 2)


def _augment(batch: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Random horizontal flips and brightness/contrast jitter, per image."""
    x = batch.float() * (1.0 / 255.0)
    n = x.shape[0]
    flip = torch.rand(n, generator=generator) < 0.5
    x = torch.where(flip.view(n, 1, 1, 1).to(x.device), x.flip(3), x)
    gain = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=generator)
    offset = 0.1 * (torch.rand(n, 1, 1, 1, generator=generator) - 0.5)
    return (x * gain.to(x.device) + offset.to(x.device)).clamp(0, 1)


def pair_scores(model: VGG11Embedding, crops: CropSet, pairs: tuple[np.ndarray, np.ndarray],
                device: torch.device, batch: int = 256, bf16: bool = False) -> np.ndarray:
    """Single-shot DoAS of each (i, j) pair of crops."""
    first = embed(model, crops.pixels[pairs[0]], device, batch=batch, bf16=bf16)
    second = embed(model, crops.pixels[pairs[1]], device, batch=batch, bf16=bf16)
    return single_shot_doas(first, second)


def fixed_val_pairs(crops: CropSet, n_pairs: int, max_gap: int, seed: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balanced val pairs (first, second, same), the same for every epoch."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7A1]))
    half = max(1, n_pairs // 2)
    anchor, positive, negative = sample_pairs(crops, half, max_gap, rng)
    first = np.r_[anchor, anchor]
    second = np.r_[positive, negative]
    same = np.r_[np.ones(half, bool), np.zeros(half, bool)]
    return first, second, same


def train_embedding(train: CropSet, val: CropSet, settings: TrainSettings, seed: int,
                    device: torch.device, progress: bool = True
                    ) -> tuple[VGG11Embedding, pd.DataFrame]:
    """Siamese training; keeps the epoch with the best val pair accuracy.

    Each step takes ``batch_size`` anchors with one positive and one negative each, so
    pairs are balanced 1:1; the three images go through the shared network together.
    """
    seed_everything(seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xE3B]))
    generator = torch.Generator().manual_seed(seed)
    model = VGG11Embedding(settings.arch).to(device).to(memory_format=torch.channels_last)
    optimiser = torch.optim.Adam(model.parameters(), lr=settings.lr,
                                 weight_decay=settings.weight_decay)
    steps = max(1, settings.anchors_per_epoch // settings.batch_size)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, settings.epochs * steps)
    val_first, val_second, val_same = fixed_val_pairs(val, settings.val_pairs,
                                                      settings.max_frame_gap, seed)
    history, best_state, best_accuracy = [], None, -1.0
    m_pos, m_neg = settings.margins
    bf16 = use_bf16(settings.bf16, device)
    log.info("training with bf16 autocast: %s", bf16)
    for epoch in range(1, settings.epochs + 1):
        started = time.perf_counter()
        model.train()
        anchor, positive, negative = sample_pairs(train, steps * settings.batch_size,
                                                  settings.max_frame_gap, rng)
        losses = []
        bar = tqdm(range(steps), desc=f"embedding epoch {epoch}/{settings.epochs}",
                   unit="batch", disable=not progress, mininterval=2.0)
        for step in bar:
            part = slice(step * settings.batch_size, (step + 1) * settings.batch_size)
            index = np.concatenate([anchor[part], positive[part], negative[part]])
            images = _to_tensor(train.pixels[index], device)
            images = _augment(images, generator) if settings.augment else images
            images = images.contiguous(memory_format=torch.channels_last)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                feats = model(images)  # bf16 convolutions, fp32 weights, FC head and loss
            a, p, n = feats.float().chunk(3)
            same = torch.cat([torch.ones(len(a)), torch.zeros(len(a))]).to(device)
            loss = n2m_loss(torch.cat([a, a]), torch.cat([p, n]), same, m_pos, m_neg)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            scheduler.step()
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        model.eval()
        scores = pair_scores(model, val, (val_first, val_second), device, VAL_BATCH,
                             bf16=bf16)
        accuracy, threshold = max_accuracy(scores, val_same)
        val_loss = float(np.mean(np.where(val_same, np.maximum(0, (1 - scores) - m_pos),
                                          np.maximum(0, m_neg - (1 - scores)))))
        history.append({"epoch": epoch, "train_loss": float(np.mean(losses)),
                        "val_loss": val_loss, "val_accuracy": accuracy,
                        "val_threshold": threshold, "seconds": time.perf_counter() - started})
        log.info("epoch %d: train loss %.4f, val loss %.4f, val pair accuracy %.4f "
                 "(threshold %.3f), %.1f s", epoch, history[-1]["train_loss"], val_loss,
                 accuracy, threshold, history[-1]["seconds"])
        if accuracy > best_accuracy:
            best_accuracy, best_state = accuracy, copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    model.eval()
    return model, pd.DataFrame(history)


# --------------------------------------------------------------------------- inference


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


# --------------------------------------------------------------------------- model files


def save_model(path: str | Path, model: VGG11Embedding) -> None:
    save_checkpoint(path, MODEL_FORMAT, asdict(model.arch), model)


def load_model(path: str | Path, device: torch.device,
               expected: EmbeddingArch | None = None) -> VGG11Embedding:
    """Load with ``weights_only=True`` (a model file is data, never code)."""
    model = load_module(path, MODEL_FORMAT, EmbeddingArch, VGG11Embedding, expected,
                        "snakemake results/embedding/model.pt")
    return model.to(device).to(memory_format=torch.channels_last).eval()


def load_split_crops(crop_paths: list[str | Path], split_table: pd.DataFrame,
                     splits: tuple[str, ...]) -> dict[str, CropSet]:
    """Crops of the wanted splits, from every sequence's crops file."""
    from msdoas.crops import read_crop_meta, read_crop_pixels
    keys = pd.MultiIndex.from_arrays([split_table["seq"].astype(str),
                                      split_table["id"].astype(np.int64)])
    split_labels = split_table["split"].to_numpy().astype(str)
    parts: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {s: [] for s in splits}
    for path in crop_paths:
        meta = read_crop_meta(path)
        if meta.empty:
            continue
        identity = keys.get_indexer(pd.MultiIndex.from_arrays(
            [meta["seq"].astype(str), meta["id"].astype(np.int64)])).astype(np.int64)
        if (identity < 0).any():
            raise MsdoasError(f"{path}: identities missing from the split table; rebuild "
                              "results/splits/identities.parquet")
        labels = split_labels[identity]
        wanted = np.isin(labels, splits)
        if not wanted.any():
            continue
        pixels = read_crop_pixels(path, np.flatnonzero(wanted))
        for split in splits:
            rows = labels[wanted] == split
            parts[split].append((pixels[rows], identity[wanted][rows],
                                 meta["frame"].to_numpy()[wanted][rows]))
    sets = {}
    for split, chunks in parts.items():
        if not chunks:
            raise MsdoasError(f"no crops of split {split!r}: check the identity split")
        sets[split] = CropSet(pixels=np.concatenate([c[0] for c in chunks]),
                              identity=np.concatenate([c[1] for c in chunks]),
                              frame=np.concatenate([c[2] for c in chunks]))
    return sets


# --------------------------------------------------------------------------- stage entries


def train_model(crop_paths: list[Path], split_path: Path, out_model: Path, out_history: Path,
                settings: TrainSettings, seed: int, device_name: str = "auto",
                progress: bool = True) -> pd.DataFrame:
    """Stage train-embedding: train on the train identities' crops, select on val pairs,
    write the model and its per-epoch curve (train_loss, val_loss, val_accuracy,
    val_threshold, seconds)."""
    device = resolve_device(device_name)
    sets = load_split_crops(crop_paths, pd.read_parquet(split_path), ("train", "val"))
    log.info("training on %d crops (%d identities), validating on %d crops, device %s",
             len(sets["train"].pixels), len(set(sets["train"].identity)),
             len(sets["val"].pixels), device)
    model, history = train_embedding(sets["train"], sets["val"], settings, seed, device,
                                     progress=progress)
    save_model(out_model, model)
    with atomic_path(out_history) as tmp:
        history.to_csv(tmp, index=False)
    best = history.loc[history["val_accuracy"].idxmax()]
    log.info("best epoch %d: val pair accuracy %.4f at threshold %.3f; %.1f s in all",
             best["epoch"], best["val_accuracy"], best["val_threshold"],
             history["seconds"].sum())
    return history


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
