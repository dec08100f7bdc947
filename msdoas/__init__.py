"""msdoas: the Deep Multi-Shot DoAS pipeline for appearance-based multi-person tracking."""

# Huge-page tensors (THP_MEM_ALLOC_ENABLE=1, read once by PyTorch's CPU allocator) are left
# to the user: they cut a fresh tensor's page faults 512x, but every large block is then
# new mmap'ed memory, never the heap's reused pages, and the pipeline's short jobs lose:
# an evaluate-like job ran 2.7x slower with them, an embed job 1.0-1.5x
# (`python bench/hugepages.py` measures it on a machine).

__version__ = "0.1.0"
