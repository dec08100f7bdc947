"""Model files (msdoas.modelio): saved atomically with a format tag and the architecture,
loaded as data only, every refusal a ModelFileError naming the file; denormals flushed; the
bf16 policy."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import pytest
import torch
from torch import nn

from msdoas import modelio
from msdoas.errors import MsdoasError
from msdoas.modelio import (ModelFileError, bf16_supported, fast_float_mode, fit_weights,
                            flush_denormals, load_checkpoint, load_module, save_checkpoint,
                            use_bf16)

KIND = "toy-net/1"
REBUILD = "snakemake results/toy.pt"


@dataclass(frozen=True)
class ToyArch:
    width: int = 3
    dropout: float = 0.5


class ToyNet(nn.Module):
    """Linear, BatchNorm (an integer buffer too) and Dropout: eval mode changes its output."""

    def __init__(self, arch: ToyArch) -> None:
        super().__init__()
        self.arch = arch
        self.fc = nn.Linear(4, arch.width)
        self.norm = nn.BatchNorm1d(arch.width)
        self.drop = nn.Dropout(arch.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.norm(self.fc(x)))


def _trained_toy(arch: ToyArch = ToyArch()) -> ToyNet:
    torch.manual_seed(0)
    net = ToyNet(arch)
    net(torch.randn(16, 4))  # moves the BatchNorm running statistics off their defaults
    return net


def _load(path: Path, expected: ToyArch | None = None) -> nn.Module:
    return load_module(path, KIND, ToyArch, ToyNet, expected, REBUILD)


def _saved(tmp_path: Path, name: str = "toy.pt", arch: ToyArch = ToyArch()) -> tuple[Path,
                                                                                      ToyNet]:
    net = _trained_toy(arch)
    save_checkpoint(tmp_path / name, KIND, asdict(arch), net)
    return tmp_path / name, net


# --------------------------------------------------------------------------- round trip


def test_a_saved_module_loads_equal_and_in_eval_mode(tmp_path):
    path, net = _saved(tmp_path)
    loaded = _load(path, expected=ToyArch())
    assert isinstance(loaded, ToyNet) and loaded.arch == ToyArch()
    assert not loaded.training  # dropout off, running statistics used
    for name, tensor in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
    assert int(loaded.norm.num_batches_tracked) == 1  # the integer buffer travels too
    x = torch.randn(5, 4)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), net.eval()(x), rtol=0, atol=0)
    arch, state = load_checkpoint(path, KIND, REBUILD)
    assert arch == {"width": 3, "dropout": 0.5} and set(state) == set(net.state_dict())
    assert [p.name for p in tmp_path.iterdir()] == ["toy.pt"]  # no temporary left


def test_a_failed_save_keeps_the_previous_model_file(tmp_path, monkeypatch):
    path, net = _saved(tmp_path)
    before = path.read_bytes()

    def half_then_fail(payload, target):
        Path(target).write_bytes(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, KIND, asdict(ToyArch(width=5)), _trained_toy(ToyArch(width=5)))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _load(path).arch == ToyArch()
    assert [p.name for p in tmp_path.iterdir()] == ["toy.pt"]


# --------------------------------------------------------------------------- refusals


def test_a_missing_file_is_refused_with_how_to_build_it(tmp_path):
    missing = tmp_path / "none.pt"
    with pytest.raises(ModelFileError) as caught:
        _load(missing)
    assert str(caught.value).startswith(f"{missing}: model file not found")
    assert REBUILD in str(caught.value)


@pytest.mark.parametrize("cut", [0, 10, 200, -100])
def test_a_truncated_file_is_refused_naming_it(tmp_path, cut):
    path, _ = _saved(tmp_path)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[:cut])
    assert 0 <= len(truncated.read_bytes()) < len(data)
    with pytest.raises(ModelFileError) as caught:
        _load(truncated)
    message = str(caught.value)
    assert message.startswith(f"{truncated}: not a readable model file")
    assert "delete it and rebuild" in message and REBUILD in message


def test_a_file_that_is_not_a_torch_file_is_refused(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("these are not weights\n")
    with pytest.raises(ModelFileError, match=r"notes\.pt: not a readable model file"):
        _load(text)


def test_a_file_that_would_run_code_is_refused_without_running_it(tmp_path):
    """weights_only loading: a pickled callable is refused before it is called."""
    marker = tmp_path / "code-ran"

    class Payload:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    evil = tmp_path / "evil.pt"
    torch.save({"format": KIND, "arch": {}, "state_dict": {}, "extra": Payload()}, evil)
    with pytest.raises(ModelFileError, match=r"evil\.pt: not a readable model file"):
        _load(evil)
    assert not marker.exists()


@pytest.mark.parametrize("payload, found", [
    ({"format": "other-net/1", "arch": {"width": 3}, "state_dict": {}}, "'other-net/1'"),
    ({"arch": {"width": 3}, "state_dict": {}}, "None"),  # no format tag
    ({"format": KIND, "arch": [3], "state_dict": {}}, repr(KIND)),  # arch not a mapping
    ([1, 2, 3], "None"),  # not even a mapping
])
def test_a_file_of_another_kind_is_refused_naming_it_and_its_format(tmp_path, payload, found):
    path = tmp_path / "other.pt"
    torch.save(payload, path)
    with pytest.raises(ModelFileError) as caught:
        _load(path)
    assert str(caught.value) == (f"{path}: not an {KIND} model file (format {found}); "
                                 f"rebuild it ({REBUILD})")


def test_a_bare_state_dict_is_refused_as_another_kind(tmp_path):
    """What ``torch.save(model.state_dict())`` writes: weights, but no format tag."""
    path = tmp_path / "bare.pt"
    torch.save(_trained_toy().state_dict(), path)
    with pytest.raises(ModelFileError, match=rf"bare\.pt: not an {KIND} model file"):
        _load(path)


def test_a_model_file_of_another_architecture_is_refused(tmp_path):
    path, _ = _saved(tmp_path)
    with pytest.raises(ModelFileError) as caught:
        _load(path, expected=ToyArch(width=4))
    message = str(caught.value)
    assert message.startswith(f"{path}: built as {ToyArch()}")
    assert f"config asks for {ToyArch(width=4)}" in message and REBUILD in message


def test_unknown_architecture_fields_are_refused(tmp_path):
    net = _trained_toy()
    path = tmp_path / "newer.pt"
    save_checkpoint(path, KIND, {**asdict(ToyArch()), "depth": 7}, net)
    with pytest.raises(ModelFileError, match=r"newer\.pt: unknown architecture fields.*depth"):
        _load(path)


def test_weights_that_do_not_fit_the_declared_architecture_are_refused(tmp_path):
    net = _trained_toy(ToyArch(width=5))
    path = tmp_path / "tampered.pt"
    save_checkpoint(path, KIND, asdict(ToyArch(width=3)), net)  # declares 3, holds 5
    with pytest.raises(ModelFileError) as caught:
        _load(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: weights do not fit {ToyArch(width=3)}")
    assert "size mismatch for fc.weight" in message


@pytest.mark.parametrize("change, problem", [
    (lambda s: s.pop("fc.bias"), "Missing key"),
    (lambda s: s.update(extra=torch.zeros(1)), "Unexpected key"),
])
def test_fit_weights_is_strict_about_missing_and_extra_weights(tmp_path, change, problem):
    state = dict(_trained_toy().state_dict())
    change(state)
    with pytest.raises(ModelFileError, match=rf"(?s)m\.pt: weights do not fit toy.*{problem}"):
        fit_weights(tmp_path / "m.pt", ToyNet(ToyArch()), state, "toy")


def test_model_file_errors_are_msdoas_errors():
    """The CLI reports MsdoasError as a plain message, not a traceback."""
    assert issubclass(ModelFileError, MsdoasError)


# --------------------------------------------------------------------------- denormals


def test_flush_denormals_zeroes_only_the_subnormal_values():
    tiny = torch.finfo(torch.float32).tiny
    values = torch.tensor([1e-40, -1e-40, 1e-45, tiny, -tiny, 1e-30, 0.5, 0.0, -3.0])
    assert values[:3].abs().lt(tiny).all() and values[:3].ne(0).all()  # really subnormal
    flushed = flush_denormals(values)
    assert flushed.tolist() == [0.0, 0.0, 0.0, *values[3:].tolist()]
    assert values[0] != 0  # the input is left alone
    half = torch.tensor([1e-5, 1e-3], dtype=torch.float16)  # float16 tiny is 6.1e-5
    assert flush_denormals(half).tolist() == [0.0, half[1].item()]
    assert flush_denormals(half).dtype == torch.float16
    counts = torch.tensor([0, 1, 7])
    assert torch.equal(flush_denormals(counts), counts)


def test_saved_and_loaded_weights_have_no_denormals(tmp_path):
    net = _trained_toy()
    with torch.no_grad():
        net.fc.weight[0, 0] = 1e-40
        net.fc.weight[0, 1] = 1e-30  # small but normal: kept
    path = tmp_path / "toy.pt"
    save_checkpoint(path, KIND, asdict(ToyArch()), net)
    assert net.fc.weight[0, 0] != 0  # saving does not touch the live model
    _, state = load_checkpoint(path, KIND, REBUILD)
    assert state["fc.weight"][0, 0].item() == 0
    assert state["fc.weight"][0, 1].item() == pytest.approx(1e-30)
    # A file written some other way with denormals in it is flushed on loading.
    raw = {"format": KIND, "arch": asdict(ToyArch()),
           "state_dict": {k: v.clone() for k, v in net.state_dict().items()}}
    torch.save(raw, tmp_path / "raw.pt")
    assert raw["state_dict"]["fc.weight"][0, 0] != 0
    loaded = _load(tmp_path / "raw.pt")
    assert loaded.fc.weight[0, 0].item() == 0
    assert loaded.fc.weight[0, 1].item() == pytest.approx(1e-30)


def test_fast_float_mode_flushes_denormal_results():
    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush denormals (no SSE3)")
    x = torch.tensor([1e-39], dtype=torch.float32)
    assert (x * 1.0).item() != 0.0
    fast_float_mode()  # conftest turns it off again after the test
    assert (x * 1.0).item() == 0.0
    assert (torch.tensor([1e-30]) * 1.0).item() == pytest.approx(1e-30)  # normal values stay


# --------------------------------------------------------------------------- bf16 policy


def test_use_bf16_auto_on_the_cpu_agrees_with_torch():
    """``auto`` uses bf16 where torch says the CPU computes it natively (AVX512-bf16 or
    AMX), whatever CPU runs the tests."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported",
                                                          "_is_amx_tile_supported")]
    if not all(probes):
        pytest.skip("this torch does not report the CPU's bf16 support")
    native = any(probe() for probe in probes)
    cpu = torch.device("cpu")
    assert use_bf16("auto", cpu) is native
    assert bf16_supported(cpu) is native


@pytest.mark.parametrize("setting, want", [(True, True), (False, False)])
def test_use_bf16_true_or_false_is_obeyed_on_any_device(setting, want):
    for device in ("cpu", "cuda", "cuda:1"):  # no GPU needed: nothing is asked of it
        assert use_bf16(setting, torch.device(device)) is want


@pytest.mark.parametrize("gpu, cpu", [(True, False), (False, True)])
def test_use_bf16_auto_asks_the_device_it_runs_on(monkeypatch, gpu, cpu):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: gpu)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: cpu, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    assert use_bf16("auto", torch.device("cuda:0")) is gpu
    assert use_bf16("auto", torch.device("cpu")) is cpu
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    assert use_bf16("auto", torch.device("cpu")) is True  # AMX alone is enough


def test_bf16_supported_without_torchs_cpu_probes_says_no(monkeypatch):
    """An older torch without the probes: no native bf16 assumed, nothing raised."""
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported", raising=False)
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    assert modelio.bf16_supported(torch.device("cpu")) is False
    assert use_bf16("auto", torch.device("cpu")) is False


@pytest.mark.parametrize("setting", ["false", "true", "no", 0, 1, None])
def test_use_bf16_refuses_anything_but_auto_or_a_boolean(setting):
    """A by-hand ``--settings`` with ``"bf16": "false"`` must not turn bf16 on."""
    with pytest.raises(ValueError, match="bf16 must be auto, true or false"):
        use_bf16(setting, torch.device("cpu"))
