"""DDP correctness of the training stream: disjoint shard streams per rank, equal batch counts."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from types import SimpleNamespace

import torch.distributed as dist
import torch.multiprocessing as mp

from data_prep.build import BuildOptions
from gcrafter.data.datamodule import ShardDataModule
from tests.data_fixtures import build_fake

BATCHES = 5


def _shards(tmp: Path) -> Path:
    """8 shards, one sequence each (2 clips of 4 frames)."""
    opts = BuildOptions(clip_len=4, height=8, width=16, shard_frames=8, progress=False)
    build_fake(tmp, out=tmp / "shards", opts=opts, n_seq=8, n_frames=8, height=12, width=20)
    return tmp / "shards"


def _module(root: Path, workers: int = 0) -> ShardDataModule:
    return ShardDataModule(root=str(root), datasets={"fake": 1.0}, batch_size=2, num_workers=workers,
                           num_frames=(2, 2), epoch_batches=BATCHES, shuffle_buffer=2, seed=7,
                           persistent_workers=False)


def _sequences(keys: list[str]) -> set[str]:
    return {k.split("/")[1] for k in keys}


def _worker(rank: int, world: int, root: str, port: int, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        keys, n = [], 0
        for b in _module(Path(root), workers=1).train_dataloader():
            keys += b["key"]
            n += 1
        gathered = [None] * world
        dist.all_gather_object(gathered, {"rank": rank, "batches": n, "keys": keys})
        if rank == 0:
            Path(out).write_text(json.dumps(gathered))
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _expected(rank: int) -> set[str]:
    """Shard i holds seq_i; with 8 shards, 2 ranks and 1 worker each, rank r owns the shards i % 2 == r."""
    return {f"seq_{i}" for i in range(8) if i % 2 == rank}


def test_two_processes_get_disjoint_streams_and_equal_batches(tmp_path):
    root = _shards(tmp_path)
    out = tmp_path / "ranks.json"
    # torch.multiprocessing's spawn API; the fork start method avoids re-importing torch in each rank
    mp.start_processes(_worker, args=(2, str(root), _free_port(), str(out)), nprocs=2, join=True,
                       start_method="fork")
    r0, r1 = json.loads(out.read_text())
    assert r0["batches"] == r1["batches"] == BATCHES
    assert len(r0["keys"]) == len(r1["keys"]) == 2 * BATCHES
    assert _sequences(r0["keys"]) <= _expected(0) and _sequences(r1["keys"]) <= _expected(1)


def test_rank_comes_from_the_attached_trainer(tmp_path):
    root = _shards(tmp_path)
    seqs = []
    for rank in (0, 1):
        dm = _module(root)
        dm.trainer = SimpleNamespace(global_rank=rank, world_size=2)
        stream = dm.train_stream()
        assert (stream.rank, stream.world_size) == (rank, 2)
        seqs.append(_sequences([k for b in dm.train_dataloader() for k in b["key"]]))
        assert seqs[-1] <= _expected(rank)
