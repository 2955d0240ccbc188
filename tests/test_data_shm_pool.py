"""Reused shared-memory slots: batches are identical to fresh-segment ones, the consumer only ever holds
private copies (nothing it keeps changes), slots are freed and reused across epochs, and a worker with
no free slot falls back to a fresh segment."""

from __future__ import annotations

import pytest
import torch

from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.decode import BatchBuffer
from gcrafter.data.shm_pool import BUSY, FREE, SlotLedger, WorkerSlots, take_out
from tests.data_fixtures import fake_clip_shards


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return fake_clip_shards(tmp_path_factory.mktemp("shm"), n_seq=4)  # 4 shards of two 4-frame clips


def _dm(root, reuse, workers=2, persistent=False, mode="clip", batches=10):
    nf = (1, 1) if mode == "image" else (2, 4)
    return ShardDataModule(root=str(root), datasets={"fake": 1.0}, num_frames=nf, batch_size=3, num_workers=workers,
                           epoch_batches=batches, shuffle_buffer=4, seed=5, persistent_workers=persistent,
                           reuse_shared_memory=reuse, pin_memory=False)


KEYS = ("rgb", "depth", "mask", "K")


def _same(a, b):
    return a["key"] == b["key"] and all(torch.equal(a[k], b[k]) for k in KEYS)


@pytest.mark.parametrize("mode", ["image", "clip"])
def test_batches_equal_fresh_segments_and_stay_intact_when_kept(shards, mode):
    loader = _dm(shards, True, mode=mode).train_dataloader()
    kept = list(loader)  # the consumer keeps every batch while the workers keep refilling their slots
    fresh = list(_dm(shards, False, mode=mode).train_dataloader())
    assert len(kept) == len(fresh) == 10
    assert all(_same(a, b) for a, b in zip(kept, fresh))
    for b in kept:
        assert "lease" not in b
        assert not any(b[k].is_shared() for k in KEYS)  # private copies: nothing the workers write reaches them
        assert b["rgb"].shape[2] == 3 and b["rgb"].stride()[-1] != 1  # still the channels-last view
    ledger = loader.stream.ledger
    assert ledger.taken >= 6  # most batches came through a slot (the first ones may be fresh)
    assert int((ledger.flags == BUSY).sum()) <= ledger.flags.numel()


def test_persistent_workers_reuse_their_slots_every_epoch(shards):
    loader = _dm(shards, True, persistent=True, batches=6).train_dataloader()
    ref = _dm(shards, False, persistent=True, batches=6).train_dataloader()
    taken = []
    for _ in range(3):
        got, want = list(loader), list(ref)
        assert all(_same(a, b) for a, b in zip(got, want)) and len(got) == 6
        taken.append(loader.stream.ledger.taken)
    assert taken[2] - taken[1] >= 4  # the third epoch still goes through the slots


def test_no_workers_or_switched_off_means_no_ledger(shards):
    for dm in (_dm(shards, True, workers=0), _dm(shards, False)):
        loader = dm.train_dataloader()
        assert all("lease" not in b for b in loader)
        assert loader.stream.ledger is None


def test_worker_slots_grow_reuse_and_fall_back_when_busy():
    ledger = SlotLedger(workers=1, slots=2)
    slots = WorkerSlots(ledger, 0)
    s0, lease0 = slots.acquire(100)
    s1, lease1 = slots.acquire(50)
    assert (lease0, lease1) == ((0, 0), (0, 1)) and s0.is_shared() and s0.nbytes() >= 100
    s2, lease2 = slots.acquire(10)
    assert lease2 is None and s2.is_shared()  # every slot busy: a fresh segment, nobody waits
    ledger.free(0, 0)
    s3, lease3 = slots.acquire(80)
    assert lease3 == (0, 0) and s3.data_ptr() == s0.data_ptr()  # reused
    ledger.free(0, 1)
    s4, lease4 = slots.acquire(4000)
    assert lease4 == (0, 1) and s4.nbytes() >= 4000  # grown for a larger batch
    slots.reset()
    assert int((ledger.flags == FREE).sum()) == 2
    assert (slots.reused, slots.fresh) == (1, 4)


def test_take_out_copies_once_keeps_views_and_frees():
    ledger = SlotLedger(workers=1, slots=1)
    buf = BatchBuffer(2, 3, 4, 5, slots=WorkerSlots(ledger, 0))
    for t in buf.t.values():
        t.view(-1).copy_(torch.arange(t.numel()) % 3 if t.dtype == torch.bool else torch.arange(t.numel()) % 251)
    batch = buf.batch()
    assert batch["lease"] == (0, 0) and int(ledger.flags[0, 0]) == BUSY
    want = {k: batch[k].clone() for k in KEYS}
    out = take_out(batch, ledger)
    assert int(ledger.flags[0, 0]) == FREE and "lease" not in out
    storages = {out[k].untyped_storage().data_ptr() for k in KEYS}
    assert len(storages) == 1  # one private copy, tensors still views of one storage
    for k in KEYS:
        assert torch.equal(out[k], want[k]) and out[k].stride() == want[k].stride() and not out[k].is_shared()
    buf.t["depth"].fill_(7)  # the worker refills the slot ...
    assert torch.equal(out["depth"], want["depth"])  # ... the taken batch does not change


def test_pinned_batches_free_the_slot_without_a_copy(monkeypatch):
    ledger = SlotLedger(workers=1, slots=1)
    batch = BatchBuffer(1, 1, 2, 2, slots=WorkerSlots(ledger, 0)).batch()
    monkeypatch.setattr(torch.Tensor, "is_pinned", lambda self, *a, **k: True)  # as after the pin thread
    ptr = batch["depth"].data_ptr()
    out = take_out(batch, ledger)
    assert int(ledger.flags[0, 0]) == FREE and out["depth"].data_ptr() == ptr


def test_ledger_checks_its_sizes():
    with pytest.raises(ValueError, match="workers >= 1 and slots >= 1"):
        SlotLedger(0, 3)


def test_a_shrunk_batch_keeps_its_lease(shards, monkeypatch):
    """A batch that loses a broken clip (no replacement) still frees its slot when taken out."""
    import types

    import gcrafter.data.pipeline as pipeline
    from gcrafter.data.tario import tar_samples

    url = sorted(str(p) for p in (shards / "fake").glob("train-*.tar"))[0]
    good = next(iter(tar_samples([{"url": url}], lambda e: True)))
    broken = {k: v for k, v in good.items() if not k.endswith("depth.png")}  # no depth members
    monkeypatch.setattr(pipeline, "get_worker_info", lambda: types.SimpleNamespace(id=0))
    ledger = SlotLedger(workers=1, slots=1)
    filler = pipeline._Filler(None, "ignore", WorkerSlots(ledger, 0))
    jobs = [pipeline._Job(good, [0, 1], 1.0), pipeline._Job(broken, [0, 1], 1.0)]
    batch = filler.fill(jobs, None, 2)
    assert batch["depth"].shape[0] == 1 and batch["lease"] == (0, 0)
    out = take_out(batch, ledger)
    assert int(ledger.flags[0, 0]) == FREE and out["depth"].shape[:2] == (1, 2) and not out["depth"].is_shared()
