"""Reused shared-memory batch storages: no fresh pages for every batch a worker hands over.

A DataLoader worker hands its batch to the main process in shared memory. A fresh segment per batch
costs a page fault (and zeroing) for every 4 KB of it, in the worker that fills it: about 0.5 ms a
frame at 320x640 on a VM, roughly 15 % of decoding a frame. Here each worker keeps ``slots`` storages
and fills one that is free; the main process takes the batch out of the slot at once and frees it:

- with ``pin_memory``, the DataLoader's pin thread has already copied every tensor into pinned memory,
  so the slot is freed with no copy;
- otherwise the batch is copied into private memory (one ``memcpy`` of the batch's bytes).

Either way the consumer only ever sees its own copy, so nothing it keeps can change under it. The flags
(``FREE``/``BUSY``, one byte per slot) live in a small shared tensor created in the main process before
the workers start; a worker sets ``BUSY``, the main process sets ``FREE``. A worker with no free slot
(the main process is slow, or batches were dropped) allocates a fresh segment as before, so nothing
ever waits. At the start of each pass over the stream a worker frees its own slots: the DataLoader
discards the previous pass's unread batches, so nobody will read those slots.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["BUSY", "FREE", "SlotLedger", "WorkerSlots", "take_out"]

FREE, BUSY = 0, 1


class SlotLedger:
    """``[workers, slots]`` uint8 flags in shared memory (create it in the main process, before the workers)."""

    def __init__(self, workers: int, slots: int) -> None:
        if workers < 1 or slots < 1:
            raise ValueError(f"SlotLedger needs workers >= 1 and slots >= 1, got {workers}, {slots}")
        self.flags = torch.zeros(workers, slots, dtype=torch.uint8).share_memory_()  # [W, S]
        self.mapped: dict[tuple[int, int], torch.UntypedStorage] = {}  # main process: slot -> its storage
        self.taken = 0  # main process: leased batches taken out

    def __getstate__(self) -> dict:
        return {"flags": self.flags, "mapped": {}, "taken": 0}  # the main process's mappings stay there

    @property
    def slots(self) -> int:
        return int(self.flags.shape[1])

    def free(self, worker: int, slot: int, storage: torch.UntypedStorage | None = None) -> None:
        """Mark the slot free. ``storage``: the slot's storage as received here, kept so that the next batch
        in this slot maps to the same, already faulted-in memory (torch's shared-storage cache finds it)."""
        if storage is not None:
            self.mapped[(worker, slot)] = storage
        self.taken += 1
        self.flags[worker, slot] = FREE


class WorkerSlots:
    """One worker's storages (``ledger.slots`` of them, grown to the largest batch asked for)."""

    def __init__(self, ledger: SlotLedger, worker: int) -> None:
        self.ledger, self.worker = ledger, int(worker)
        self.storages: list[torch.UntypedStorage | None] = [None] * ledger.slots
        self.reused = 0
        self.fresh = 0

    def reset(self) -> None:
        """Free every slot of this worker (a new pass over the stream: earlier batches are discarded)."""
        self.ledger.flags[self.worker].fill_(FREE)

    def acquire(self, nbytes: int) -> tuple[torch.UntypedStorage, tuple[int, int] | None]:
        """A shared storage of at least ``nbytes`` and its lease ``(worker, slot)``; a fresh storage and
        ``None`` when every slot is busy."""
        row = self.ledger.flags[self.worker]
        for slot in range(len(self.storages)):
            if int(row[slot]) != FREE:
                continue
            storage = self.storages[slot]
            if storage is None or storage.nbytes() < nbytes:
                storage = self.storages[slot] = torch.UntypedStorage._new_shared(max(nbytes, 1))
                self.fresh += 1
            else:
                self.reused += 1
            row[slot] = BUSY
            return storage, (self.worker, slot)
        self.fresh += 1
        return torch.UntypedStorage._new_shared(max(nbytes, 1)), None


def _span_bytes(t: torch.Tensor) -> int:
    """Bytes of its storage that ``t`` reaches, from the storage start."""
    if t.numel() == 0:
        return t.storage_offset() * t.element_size()
    last = sum((n - 1) * s for n, s in zip(t.shape, t.stride()))
    return (t.storage_offset() + last + 1) * t.element_size()


def take_out(batch: dict, ledger: SlotLedger | None) -> dict:
    """In the main process: a batch with a ``lease`` no longer uses its slot (see the module docstring).

    The batch's tensors are views of the slot's one storage (:class:`gcrafter.data.decode.BatchBuffer`):
    they are copied together (one copy of the bytes they use), keeping their offsets, shapes and strides,
    and the slot is freed. Batches without a lease pass unchanged.
    """
    lease = batch.pop("lease", None)
    if lease is None or ledger is None:
        return batch
    tensors = {k: v for k, v in batch.items() if isinstance(v, torch.Tensor)}
    slot_storage = None
    if tensors and not all(t.is_pinned() for t in tensors.values()):
        slot_storage = next(iter(tensors.values())).untyped_storage()
        used = max(_span_bytes(t) for t in tensors.values())
        src = torch.empty(0, dtype=torch.uint8).set_(slot_storage)[:used]  # [used]
        dst = torch.empty(used, dtype=torch.uint8)  # [used] private
        np.copyto(dst.numpy(), src.numpy())  # one memcpy on this thread (torch's copy_ would wake its pool)
        storage = dst.untyped_storage()
        for k, t in tensors.items():
            batch[k] = torch.empty(0, dtype=t.dtype).set_(storage, t.storage_offset(), t.shape, t.stride())
    ledger.free(*lease, storage=slot_storage)
    return batch
