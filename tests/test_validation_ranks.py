"""Validation dealt out to the ranks: each batch of the fixed set is scored once, every rank runs as many
batches, and the scores equal a one-device validation (``ValStream`` rank/world, ``val_index``, ``val_pad``)."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader

from data_prep.build import BuildOptions
from gcrafter.data import ShardDataModule
from gcrafter.data.stream import ValStream
from gcrafter.models.priors import get_prior
from gcrafter.tasks.unet import UNetStage1Task
from tests.data_fixtures import build_fake
from tests.unet_fixtures import TINY_SVD, TINY_UNET, adamw, one_thread, write_vae_export

CLIPS = 5  # validation clips of the fixed set (one per batch): 5 batches do not split evenly over 2 or 3 ranks


@pytest.fixture(scope="module")
def datamodule(tmp_path_factory):
    """``fake``: 4 sequences x 8 frames at 16x32 in clips of 4 (8 clips); the validation set is its first 5."""
    tmp = tmp_path_factory.mktemp("ranks")
    opts = BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, progress=False)
    build_fake(tmp, out=tmp / "shards", opts=opts, n_seq=4, n_frames=8, height=24, width=40)
    dm = ShardDataModule(str(tmp / "shards"), datasets=["fake"], mode="clip", num_frames=(2, 2), batch_size=1,
                         num_workers=0, val_clips=CLIPS)
    dm.setup("validate")
    return dm


def _stream(dm, rank=0, world=1, **kw) -> ValStream:
    return ValStream(dm.val_sources, num_frames=2, clips=CLIPS, batch_size=1, rank=rank, world_size=world, **kw)


def _seen(dm, rank, world):
    return [(b["val_index"], b["key"][0], bool(b.get("val_pad"))) for b in _stream(dm, rank, world)]


@pytest.mark.parametrize("world", [2, 3, 8])
def test_each_batch_is_run_by_one_rank_and_every_rank_runs_as_many(datamodule, world):
    alone = _seen(datamodule, 0, 1)
    assert [i for i, _, _ in alone] == list(range(CLIPS)) and not any(pad for _, _, pad in alone)
    ranks = [_seen(datamodule, r, world) for r in range(world)]
    assert {len(seen) for seen in ranks} == {-(-CLIPS // world)}  # ceil(n / w) on every rank
    scored = sorted((i, key) for seen in ranks for i, key, pad in seen if not pad)
    assert scored == [(i, key) for i, key, _ in alone]  # every batch once, with its place in the set
    for r, seen in enumerate(ranks):
        assert [i for i, _, pad in seen if not pad] == list(range(r, CLIPS, world))
        pads = [key for _, key, pad in seen if pad]
        assert len(pads) == (0 if r < CLIPS % world or CLIPS % world == 0 else 1)
        if pads and r >= CLIPS:  # nothing of its own: the set's first batch stands in
            assert pads == [alone[0][1]]


def test_a_batch_that_does_not_decode_is_stood_in_for(datamodule, monkeypatch):
    import gcrafter.data.stream as stream

    broken = _seen(datamodule, 0, 1)[2][1]  # rank 0's second batch of 2 ranks
    real = stream.decode_into

    def decode_into(sample, *args, **kwargs):
        if broken == f"fake/{sample['__key__']}":  # batch keys are "<dataset>/<sample key>"
            raise ValueError("corrupt member")
        return real(sample, *args, **kwargs)

    monkeypatch.setattr(stream, "decode_into", decode_into)
    rank0, rank1 = _seen(datamodule, 0, 2), _seen(datamodule, 1, 2)
    assert len(rank0) == len(rank1) == 3
    assert broken not in [key for _, key, pad in rank0 if not pad]
    assert [pad for _, _, pad in rank0] == [False, False, True]  # 0 and 4, then a rerun of 4
    assert [pad for _, _, pad in rank1] == [False, False, True]  # 1 and 3, then the last round's stand-in


@pytest.mark.usefixtures(one_thread.__name__)
def test_scores_over_ranks_equal_one_device(datamodule, tmp_path):
    """The diffusion UNet's validation noise is seeded by the batch's place in the set, so two ranks' metric
    states add up to the one-device ones; a stand-in adds nothing to the logged means."""
    torch.manual_seed(0)
    task = UNetStage1Task(svd=TINY_SVD, unet=TINY_UNET, prior=get_prior("synthetic"), optimizer=adamw(),
                          variant="diff", init_from=str(write_vae_export(tmp_path / "vae"))).eval()

    def batches(rank, world):
        return [datamodule.on_after_batch_transfer(b, 0) for b in _stream(datamodule, rank, world)]

    def states(runs):
        task.val_metrics.reset()
        with torch.no_grad():
            for run in runs:
                for idx, b in enumerate(run):
                    task.validation_step(b, idx)
        values = {k: float(v) for k, v in task.val_metrics.compute().items()}
        task.val_metrics.reset()
        return values

    one = states([batches(0, 1)])
    two = states([batches(0, 2), batches(1, 2)])
    assert one.keys() == two.keys()
    for k in one:
        assert two[k] == pytest.approx(one[k], rel=1e-5, abs=1e-7), k

    rank1 = batches(1, 2)  # 1 and 3, then a stand-in
    assert rank1[-1]["val_pad"]

    def logged(run):
        trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path)
        trainer.validate(task, DataLoader(run, batch_size=None), verbose=False)
        return {k: float(v) for k, v in trainer.callback_metrics.items()}

    with_pad, without = logged(rank1), logged(rank1[:-1])
    assert with_pad.keys() == without.keys() and "val/loss" in with_pad
    for k in without:
        assert with_pad[k] == pytest.approx(without[k], rel=1e-5, abs=1e-7), k
