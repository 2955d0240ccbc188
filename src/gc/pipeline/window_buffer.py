"""Per-frame conditioning of the frames the current and next windows need, in one preallocated buffer each.

``append`` writes a chunk's tensors (``[n, ...]`` each: video latents, prior latents, CLIP embeddings) after the
frames held; ``window(s, e)`` returns views ``[1, e - s, ...]`` of frames ``[s, e)`` (no copy); ``release(before)``
forgets the frames before ``before``. The held frames move to the front of the buffer only when a chunk would
not fit behind them (at most ``overlap + chunk`` frames copied per window), so no buffer is concatenated again
at every window.
"""

from __future__ import annotations

import torch

__all__ = ["WindowBuffer"]


class WindowBuffer:
    """Frames ``[start, end)`` of ``k`` per-frame tensors, in buffers of ``capacity`` frames (rows)."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self.bufs: list[torch.Tensor] | None = None
        self.start = self.end = 0  # global frame indices held
        self.row = 0  # buffer row of frame ``start``

    def __len__(self) -> int:
        return self.end - self.start

    def append(self, *tensors: torch.Tensor) -> None:
        n = int(tensors[0].shape[0])
        if self.bufs is None:
            self.bufs = [torch.empty((self.capacity, *t.shape[1:]), dtype=t.dtype, device=t.device) for t in tensors]
        held = len(self)
        if held + n > self.capacity:
            raise RuntimeError(f"WindowBuffer: {held} + {n} frames exceed its capacity of {self.capacity}")
        if self.row + held + n > self.capacity:  # move the held frames to the front
            for b in self.bufs:
                b[:held] = b[self.row : self.row + held].clone()
            self.row = 0
        a = self.row + held
        for b, t in zip(self.bufs, tensors):
            b[a : a + n] = t
        self.end += n

    def window(self, s: int, e: int) -> list[torch.Tensor]:
        """Views ``[1, e - s, ...]`` of frames ``[s, e)`` (which must be held)."""
        if s < self.start or e > self.end:
            raise RuntimeError(f"WindowBuffer: frames [{s}, {e}) requested, [{self.start}, {self.end}) held")
        a = self.row + s - self.start
        return [b[a : a + e - s][None] for b in self.bufs]

    def release(self, before: int) -> None:
        drop = min(before, self.end) - self.start
        if drop > 0:
            self.row += drop
            self.start += drop
