"""glibc ``malloc`` tuning for the processes that assemble batches.

A clip-mode batch is tens of MB (``[B, T, 320, 640]`` frames). glibc serves allocations above its mmap
threshold (at most 32 MB) with fresh ``mmap`` pages and returns them on free, so every batch pays one page
fault per 4 KB page again (about 0.5 ms a frame on a VM). Raising the mmap and trim thresholds keeps large
blocks in the heap and reuses freed ones, as jemalloc/tcmalloc-based loaders do. The change is
process-wide, so it is applied only in the processes that run the training stream (DataLoader workers, or
the main process with ``num_workers=0``), once, and only where glibc is the allocator.
"""

from __future__ import annotations

import ctypes
import logging

__all__ = ["retain_freed_memory"]

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1  # glibc mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
_applied: int | None = None


def retain_freed_memory(threshold: int = 1 << 30) -> bool:
    """Serve allocations below ``threshold`` bytes from the heap and keep up to ``threshold`` freed bytes.

    Returns True when applied (now or earlier in this process), False where ``mallopt`` is unavailable.
    """
    global _applied
    if _applied is not None:
        return True
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl without mallopt, Windows)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    if mallopt(M_MMAP_THRESHOLD, int(threshold)) != 1 or mallopt(M_TRIM_THRESHOLD, int(threshold)) != 1:
        log.debug("mallopt refused the thresholds; batch buffers use fresh pages")
        return False
    _applied = int(threshold)
    return True
