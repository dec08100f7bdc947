"""Model files: a format tag, the architecture and the weights, loaded as data only.

``torch.load(..., weights_only=True)`` refuses anything but tensors and plain containers, so
a model file can never run code. Every failure names the file and what to do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from msdoas.atomic import atomic_path
from msdoas.errors import MsdoasError


class ModelFileError(MsdoasError):
    """A model file is unreadable, of another kind, or does not fit the configured net."""


def flush_denormals(tensor: torch.Tensor) -> torch.Tensor:
    """Denormal floats set to zero: weight decay leaves dead units with denormal weights, and
    CPUs compute with denormals up to 100 times slower (seen: a 500x512 linear, 43 ms -> 0.4)."""
    if tensor.is_floating_point():
        tiny = torch.finfo(tensor.dtype).tiny
        return torch.where(tensor.abs() < tiny, torch.zeros_like(tensor), tensor)
    return tensor


def fast_float_mode() -> None:
    """Flush denormals to zero in every CPU op of this process (deterministic, and fast)."""
    torch.set_flush_denormal(True)


def save_checkpoint(path: str | Path, kind: str, arch: dict[str, Any], model: nn.Module) -> None:
    payload = {"format": kind, "arch": arch,
               "state_dict": {k: flush_denormals(v.detach().cpu())
                              for k, v in model.state_dict().items()}}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path, kind: str, rebuild: str) -> tuple[dict[str, Any],
                                                                        dict[str, torch.Tensor]]:
    """(arch, state_dict) of a model file of format ``kind``; ``rebuild`` says how to remake it."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelFileError(f"{path}: model file not found; build it first "
                             f"({rebuild})") from None
    except Exception as exc:  # torch raises many types for a corrupt or foreign file
        raise ModelFileError(f"{path}: not a readable model file ({exc.__class__.__name__}: "
                             f"{str(exc)[:200]}); delete it and rebuild ({rebuild})") from None
    found = payload.get("format") if isinstance(payload, dict) else None
    if found != kind or not isinstance(payload.get("arch"), dict):
        raise ModelFileError(f"{path}: not an {kind} model file (format {found!r}); "
                             f"rebuild it ({rebuild})")
    return payload["arch"], payload["state_dict"]


def fit_weights(path: str | Path, model: nn.Module, state: dict[str, torch.Tensor],
                description: str) -> None:
    """Load ``state`` into ``model``, naming the file and the mismatch if they do not fit."""
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ModelFileError(f"{Path(path)}: weights do not fit {description}: "
                             f"{str(exc)[:300]}") from None


def load_module(path: str | Path, kind: str, arch_type: type, build, expected=None,
                rebuild: str = "") -> nn.Module:
    """Load a model file of format ``kind`` into ``build(arch)``, checking the architecture."""
    raw, state = load_checkpoint(path, kind, rebuild)
    try:
        arch = arch_type(**raw)
    except TypeError as exc:
        raise ModelFileError(f"{Path(path)}: unknown architecture fields ({exc})") from None
    if expected is not None and arch != expected:
        raise ModelFileError(f"{Path(path)}: built as {arch}, but the config asks for "
                             f"{expected}; retrain it ({rebuild})")
    module = build(arch)
    fit_weights(path, module, {k: flush_denormals(v) for k, v in state.items()}, str(arch))
    return module.eval()


def bf16_supported(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    probe = getattr(torch.cpu, "_is_avx512_bf16_supported", None)
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
    return bool((probe and probe()) or (amx and amx()))


def use_bf16(setting: str | bool, device: torch.device) -> bool:
    """``bf16: auto`` uses bf16 where the CPU or GPU computes it natively; a string other
    than ``auto`` (``"false"`` from a by-hand ``--settings``) is refused, not read as true."""
    if setting == "auto":
        return bf16_supported(device)
    if not isinstance(setting, bool):
        raise ValueError(f"bf16 must be auto, true or false, not {setting!r}")
    return setting
