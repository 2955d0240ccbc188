"""The training stream's randomness: ranks and workers draw different streams, the same position draws the
same batches, and a run resumed in the middle of an epoch draws what the uninterrupted run would have."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from data_prep.build import BuildOptions
from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.decode import finish_depth
from gcrafter.data.stream import TrainStream
from tests.data_fixtures import build_fake


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("rng")
    opts = BuildOptions(clip_len=4, height=8, width=16, shard_frames=8, progress=False)
    build_fake(tmp, out=tmp / "shards", opts=opts, n_seq=4, n_frames=8, height=12, width=20)
    return tmp / "shards"


def _module(root: Path, mode: str = "image") -> ShardDataModule:
    return ShardDataModule(root=str(root), datasets={"fake": 1.0}, mode=mode, batch_size=3, num_workers=0,
                           num_frames=(2, 3) if mode == "clip" else (1, 1), random_resize=(1.0, 1.5),
                           epoch_batches=6, shuffle_buffer=4, seed=3, pin_memory=False)


def _fingerprint(batch: dict) -> tuple:
    """What a batch drew: its keys, T and its exact depth (the zoom shows in it)."""
    batch = finish_depth(batch)
    return tuple(batch["key"]), batch["depth"].shape[1], float(batch["depth"].double().sum())


def _draw(stream: TrainStream, n: int, worker=(0, 1)) -> list[tuple]:
    stream._worker = lambda: worker  # what get_worker_info() says inside a DataLoader worker
    it = iter(stream)
    return [_fingerprint(next(it)) for _ in range(n)]


def _stream(root: Path, mode: str, rank: int = 0, world: int = 2, epoch: int = 0, skip: int = 0) -> TrainStream:
    dm = _module(root, mode)
    dm._rank_world = lambda: (rank, world)
    stream = dm.train_stream()
    stream.epoch, stream.skip_batches = epoch, skip
    return stream


@pytest.mark.parametrize("mode", ["image", "clip"])
def test_ranks_workers_and_epochs_draw_different_streams(root, mode):
    base = _draw(_stream(root, mode), 4)
    assert _draw(_stream(root, mode), 4) == base  # the same position: the same batches
    assert _draw(_stream(root, mode, rank=1), 4) != base
    assert _draw(_stream(root, mode), 4, worker=(1, 2)) != _draw(_stream(root, mode), 4, worker=(0, 2))
    assert _draw(_stream(root, mode, epoch=1), 4) != base


@pytest.mark.parametrize("mode", ["image", "clip"])
def test_resume_mid_epoch_continues_the_stream(root, mode):
    whole = _draw(_stream(root, mode, epoch=2), 6)
    assert _draw(_stream(root, mode, epoch=2, skip=4), 2) == whole[4:]
    # two workers: the loader takes their batches in turn, so after 5 batches worker 0 made 3 and worker 1 made 2
    w0, w1 = (_draw(_stream(root, mode, epoch=2), 5, worker=(w, 2)) for w in (0, 1))
    assert _draw(_stream(root, mode, epoch=2, skip=5), 2, worker=(0, 2)) == w0[3:5]
    assert _draw(_stream(root, mode, epoch=2, skip=5), 2, worker=(1, 2)) == w1[2:4]


def test_a_persistent_worker_copy_moves_to_the_next_epoch():
    stream = TrainStream.__new__(TrainStream)
    stream.epoch, stream.skip_batches, stream._iters = 4, 7, 0
    assert stream.position(1, 2) == (4, 3)  # the resumed epoch: worker 1 of 2 made batches 1, 3, 5
    stream._iters = 1
    assert stream.position(1, 2) == (5, 0)  # its next pass is the next epoch, from its start


def test_datamodule_takes_the_position_from_the_trainer(root):
    dm = _module(root)
    dm.setup("fit")
    trainer = SimpleNamespace(global_step=8, accumulate_grad_batches=2, current_epoch=2, num_training_batches=6,
                              global_rank=0, world_size=1)
    dm.trainer = trainer
    assert dm._training_position() == (2, 4)  # 16 batches trained = two epochs of 6, then 4 of epoch 2
    loader = dm.train_dataloader()
    resumed = [_fingerprint(b) for _, b in zip(range(2), loader)]
    trainer.global_step = 6  # the uninterrupted run at the start of epoch 2
    whole = [_fingerprint(b) for _, b in zip(range(6), dm.train_dataloader())]
    assert resumed == whole[4:]
