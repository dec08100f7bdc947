"""Embedding throughput against the machine's matmul roofline, measured in one run.

    python bench/embedding.py [--threads 2] [--batch 64] [--seconds 3] [--out FILE.json]

Reports crops/s of the default (config.yaml) and the paper-size VGG11 net in fp32 and bf16,
eager and compiled (the forward pass ``msdoas.embedding.inference.embed`` runs, uint8 crops in,
1000-d features out), the GFLOP/s they reach, and the ratio of that to the fp32 and bf16
matmul GFLOP/s measured in the same process; compiled rows also give the seconds the first
call took (compilation). Ratios, not absolute times, are what to compare across machines.
Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from msdoas.config import load_config
from msdoas.settings import stage_settings
from msdoas.embedding.inference import compile_available, inference_forward
from msdoas.embedding.net import EmbeddingArch, VGG11Embedding, flops_per_crop
from msdoas.embedding.training import TrainSettings
from msdoas.modelio import bf16_supported


def timed(fn, seconds: float) -> float:
    """Best seconds per call over repeated calls for about ``seconds`` (after a warm-up)."""
    fn()
    best, spent = float("inf"), 0.0
    while spent < seconds:
        start = time.perf_counter()
        fn()
        elapsed = time.perf_counter() - start
        best, spent = min(best, elapsed), spent + elapsed
    return best


def matmul_gflops(dtype: torch.dtype, seconds: float, n: int = 2048) -> float:
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    return 2 * n ** 3 / timed(lambda: torch.mm(a, b), seconds) / 1e9


def crops_per_second(arch: EmbeddingArch, bf16: bool, compiled: bool, batch: int,
                     seconds: float) -> tuple[float, float]:
    """(crops/s, seconds of the first call)."""
    model = VGG11Embedding(arch).eval().to(memory_format=torch.channels_last)
    images = torch.randint(0, 256, (batch, 3, 128, 64), dtype=torch.uint8)
    images = images.contiguous(memory_format=torch.channels_last)
    forward = inference_forward(model, bf16, compiled, batch, torch.device("cpu"))

    def run() -> None:
        with torch.inference_mode():
            forward(images)

    start = time.perf_counter()
    run()
    first = time.perf_counter() - start
    return batch / timed(run, seconds), first


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--out", help="also write the figures as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    native_bf16 = bf16_supported(torch.device("cpu"))
    # The roofline is measured before and after the nets and the best kept: a burst of load
    # from elsewhere during one measurement would otherwise inflate every ratio.
    roof = {"fp32": matmul_gflops(torch.float32, args.seconds),
            "bf16": matmul_gflops(torch.bfloat16, args.seconds)}
    default = TrainSettings.from_config(stage_settings(load_config(), "train-embedding")).arch
    nets = {"default": default, "paper": EmbeddingArch(width=1.0, fc=4096, batch_norm=False)}
    modes = ("eager", "compiled") if compile_available(torch.device("cpu")) else ("eager",)
    rows = []
    for name, arch in nets.items():
        for dtype in ("fp32", "bf16"):
            for mode in modes:
                rate, first = crops_per_second(arch, dtype == "bf16", mode == "compiled",
                                               args.batch, args.seconds)
                gflops = rate * flops_per_crop(arch) / 1e9
                rows.append({"net": name, "dtype": dtype, "mode": mode,
                             "gflop_per_crop": flops_per_crop(arch) / 1e9,
                             "crops_per_s": rate, "gflops": gflops, "first_call_s": first})
    for dtype, kind in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        roof[dtype] = max(roof[dtype], matmul_gflops(kind, args.seconds))
    for row in rows:
        row["roofline_gflops"] = roof[row["dtype"]]
        row["ratio"] = row["gflops"] / roof[row["dtype"]]
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}, "
          f"native bf16: {native_bf16}")
    print(f"matmul roofline: fp32 {roof['fp32']:.1f} GFLOP/s, bf16 {roof['bf16']:.1f} GFLOP/s")
    print(f"{'net':8} {'dtype':5} {'mode':8} {'GFLOP/crop':>10} {'crops/s':>9} {'GFLOP/s':>8} "
          f"{'ratio':>6} {'first s':>7}")
    for r in rows:
        print(f"{r['net']:8} {r['dtype']:5} {r['mode']:8} {r['gflop_per_crop']:10.3f} "
              f"{r['crops_per_s']:9.1f} {r['gflops']:8.1f} {r['ratio']:6.2f} "
              f"{r['first_call_s']:7.1f}")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as handle:
            json.dump({"roofline": roof, "native_bf16": native_bf16, "rows": rows}, handle,
                      indent=2)


if __name__ == "__main__":
    main()
