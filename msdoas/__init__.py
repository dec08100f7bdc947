"""msdoas: the Deep Multi-Shot DoAS pipeline for appearance-based multi-person tracking."""

import os

# Set before torch allocates anything: c10's CPU allocator reads it once. Without it every
# large tensor (a conv output is 67 MB at batch 64) is fresh mmap'ed memory, each 4 KiB page
# faulted in and zeroed: on this project's machine that tripled the cost of writing it, and
# the paper-size net's forward ran 1.3x slower. With it, such blocks are 2 MiB-aligned and
# advised as transparent huge pages (512x fewer faults). A value the user set is kept.
os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")

__version__ = "0.1.0"
