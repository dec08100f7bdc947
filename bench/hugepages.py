"""Huge-page tensors (THP_MEM_ALLOC_ENABLE), or the jobs' malloc settings, on and off,
for short jobs like the pipeline's.

    python bench/hugepages.py [--setting hugepages|malloc] [--repeats 3] [--out FILE.json]

PyTorch's CPU allocator reads ``THP_MEM_ALLOC_ENABLE`` once: set to 1, large blocks are
2 MiB-aligned and advised as transparent huge pages (512x fewer page faults, but each
fault zeroes 2 MiB and, on a virtual machine, asks the host for 2 MiB it may have to
assemble). Which wins depends on the machine and on its state, so this measures it: each
workload runs in a fresh process (a pipeline job pays its first touches, not a warm
allocator's), with the setting off and on alternately, ``--repeats`` times each. It prints
the median wall, user and system seconds per setting and the ratio on / off (below 1:
huge pages win). Not a test: it asserts nothing.

``--setting malloc`` measures instead what every ``python -m msdoas`` job does first
(``msdoas.cli.keep_freed_memory``: glibc keeps freed memory for the next array instead of
unmapping it), off (``MSDOAS_MALLOC=default``) and on, with huge-page tensors off; the
hugepages runs leave glibc as it is.

Workloads: ``embed``, the default embedding net's eager bf16 forward over 1,536 crops in
the config's inference batches (an embed job); ``score``, the default head scoring two
10,000-tracklet sets on a 28,000-feature bank (an evaluate job); ``bank``, a 30,000 x
1,000 feature bank built and gathered in 128-tracklet batches of 16 features through a
1000 -> 128 projection (a head job's loading and batches); ``fresh``, 2 GiB of new tensors
written once.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

WORKLOADS = ("embed", "score", "bank", "fresh")


def embed() -> None:
    import torch

    from msdoas.config import load_config
    from msdoas.embedding.inference import inference_forward
    from msdoas.embedding.net import VGG11Embedding
    from msdoas.embedding.training import TrainSettings
    from msdoas.settings import stage_settings
    config = load_config()
    arch = TrainSettings.from_config(stage_settings(config, "train-embedding")).arch
    batch = config["embedding"]["inference_batch"]
    model = VGG11Embedding(arch).eval().to(memory_format=torch.channels_last)
    forward = inference_forward(model, True, False, batch, torch.device("cpu"))
    with torch.inference_mode():
        for _ in range(1536 // batch):
            images = torch.randint(0, 256, (batch, 3, 128, 64), dtype=torch.uint8)
            forward(images.contiguous(memory_format=torch.channels_last))


def score() -> None:
    import numpy as np
    import torch

    from msdoas.features import FeatureBank, TrackletFeatures
    from msdoas.head.model import MSDoASHead
    from msdoas.head.training import HeadSettings
    from msdoas.head.training import score as score_head
    rng = np.random.default_rng(0)
    features = FeatureBank({"SYN": rng.standard_normal((28000, 1000), dtype=np.float32)})
    torch.manual_seed(0)
    head = MSDoASHead(HeadSettings().arch()).eval()
    for _ in range(2):
        data = TrackletFeatures(rows=rng.integers(0, 28000, (10000, 16)),
                                label=rng.integers(0, 2, 10000))
        score_head(head, features, data)


def bank() -> None:
    import numpy as np
    import torch
    rng = np.random.default_rng(0)
    parts = [rng.standard_normal((2000, 1000), dtype=np.float32) for _ in range(15)]
    matrix = torch.from_numpy(np.concatenate(parts))
    project = torch.nn.Linear(1000, 128)
    rows = torch.from_numpy(rng.integers(0, len(matrix), (100, 128, 16)))
    with torch.no_grad():
        for batch in rows:
            project(matrix[batch])


def fresh() -> None:
    import torch
    for _ in range(32):
        torch.empty(64 << 20, dtype=torch.uint8).fill_(1)


def worker(name: str) -> None:
    """Run one workload in this process; print its wall, user and system seconds."""
    from msdoas.cli import keep_freed_memory
    keep_freed_memory()  # as a job does (a no-op under MSDOAS_MALLOC=default)
    torch_threads = os.environ.get("OMP_NUM_THREADS")
    import torch
    if torch_threads:
        torch.set_num_threads(int(torch_threads))
    before = resource.getrusage(resource.RUSAGE_SELF)  # not the start-up and the imports
    start = time.perf_counter()
    {"embed": embed, "score": score, "bank": bank, "fresh": fresh}[name]()
    wall = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"wall": wall, "user": usage.ru_utime - before.ru_utime,
                      "sys": usage.ru_stime - before.ru_stime}))


def run_once(name: str, on: bool, setting: str = "hugepages") -> dict[str, float]:
    huge, keep = (on, False) if setting == "hugepages" else (False, on)
    env = {**os.environ, "THP_MEM_ALLOC_ENABLE": "1" if huge else "0", "OMP_NUM_THREADS": "1",
           "MSDOAS_MALLOC": "keep" if keep else "default"}
    out = subprocess.run([sys.executable, __file__, "--worker", name], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(repeats: int, setting: str = "hugepages") -> list[dict]:
    rows = []
    for name in WORKLOADS:
        runs: dict[bool, list[dict[str, float]]] = {False: [], True: []}
        for _ in range(repeats):  # alternated, so a change of the machine's state hits both
            for on in (False, True):
                runs[on].append(run_once(name, on, setting))
        row = {"workload": name, "setting": setting}
        for on, label in ((False, "off"), (True, "on")):
            for key in ("wall", "user", "sys"):
                row[f"{key}_{label}"] = statistics.median(r[key] for r in runs[on])
        row["ratio"] = row["wall_on"] / row["wall_off"]
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setting", choices=("hugepages", "malloc"), default="hugepages")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", help="also write the rows as JSON here")
    parser.add_argument("--worker", choices=WORKLOADS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker)
        return
    rows = measure(args.repeats, args.setting)
    print("| workload | wall off [s] | wall on [s] | sys off [s] | sys on [s] | on / off |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['workload']} | {r['wall_off']:.2f} | {r['wall_on']:.2f} | "
              f"{r['sys_off']:.2f} | {r['sys_on']:.2f} | {r['ratio']:.2f} |")
    if args.out:
        with open(args.out, "w") as handle:
            json.dump(rows, handle, indent=1)


if __name__ == "__main__":
    main()
