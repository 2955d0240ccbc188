"""Per-stage wall time and peak memory of the inference pipeline (prior, encode, unet, decode).

On CUDA the peak is ``torch.cuda.max_memory_allocated`` within the stage (reset when the stage starts); on the
CPU it is the growth of the process's peak resident set size (``ru_maxrss``) during the stage, which is only
meaningful for the first time a stage reaches a new high (the benchmark runs the stages in order).
"""

from __future__ import annotations

import resource
import sys
import time
from collections import defaultdict
from contextlib import contextmanager

import torch

__all__ = ["STAGES", "StageTimer", "peak_rss_bytes"]

STAGES = ("prior", "encode", "unet", "decode")


def peak_rss_bytes() -> int:
    """The process's peak resident set size in bytes (Linux reports KiB, macOS bytes)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r if sys.platform == "darwin" else r * 1024)


class StageTimer:
    """Accumulates ``seconds[stage]`` and ``peak_bytes[stage]``; stages must not nest."""

    def __init__(self, device: torch.device | str = "cpu"):
        self.device = torch.device(device)
        self.reset()

    def reset(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.peak_bytes: dict[str, int] = defaultdict(int)
        self.calls: dict[str, int] = defaultdict(int)

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @contextmanager
    def stage(self, name: str):
        cuda = self.device.type == "cuda"
        self._sync()
        if cuda:
            torch.cuda.reset_peak_memory_stats(self.device)
        rss0 = peak_rss_bytes()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._sync()
            self.seconds[name] += time.perf_counter() - t0
            self.calls[name] += 1
            peak = torch.cuda.max_memory_allocated(self.device) if cuda else peak_rss_bytes() - rss0
            self.peak_bytes[name] = max(self.peak_bytes[name], int(peak))

    def summary(self) -> dict[str, dict[str, float]]:
        """``{stage: {"seconds": s, "peak_mib": m}}`` for the stages that ran."""
        return {
            k: {"seconds": round(self.seconds[k], 4), "peak_mib": round(self.peak_bytes[k] / 2**20, 1)}
            for k in self.seconds
        }
