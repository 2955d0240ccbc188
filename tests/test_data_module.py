"""``gcrafter.data``: the training/validation streams and ``ShardDataModule`` (CPU, tiny shards)."""

from __future__ import annotations

import functools
import json
import logging
import multiprocessing as mp

import lightning as L
import numpy as np
import pytest
import torch
import webdataset as wds
from lightning.fabric.utilities.apply_func import move_data_to_device

from data_prep.build import BuildOptions
from data_prep.shards.codec import decode_depth, decode_depth_png, encode_depth, encode_depth_png
from data_prep.shards.writer import AtomicShardWriter
from data_prep.synthetic import ensure_synthetic_shards
from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.decode import decode_window, finish_depth
from gcrafter.data.resample import resample_depth, zoom_crop
from gcrafter.data.shards import ShardsNotFound
from gcrafter.data.stream import SKIPPED, _Filler, _Job, split_urls
from gcrafter.data.tario import member_bytes, tar_samples
from gcrafter.geometry import clip_scale, depth_to_points
from tests.data_fixtures import build_fake

CLIP = 4  # clip length of the fake shards


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """``fake``: 4 sequences x 8 frames at 16x32 in clips of 4 (4 shards); ``fakeval``: a val split too."""
    tmp = tmp_path_factory.mktemp("data")
    opts = BuildOptions(clip_len=CLIP, height=16, width=32, shard_frames=8, progress=False)
    build_fake(tmp, out=tmp / "shards", opts=opts, n_seq=4, n_frames=8, height=24, width=40)
    return tmp / "shards"


def _stored(root, key):
    """Stored depth ``[H, W]`` and ``K`` of the frame named by a batch key ``fake/<seq>/<pos>``."""
    _, seq, pos = key.split("/")
    pos = int(pos)
    start = pos - pos % CLIP
    urls = sorted(str(p) for p in (root / "fake").glob("train-*.tar"))
    for s in wds.DataPipeline(wds.SimpleShardList(urls), wds.tarfile_to_samples()):
        if s["__key__"] == f"{seq}/{start:06d}":
            meta = json.loads(s["meta.json"])
            i = pos - start
            return decode_depth(decode_depth_png(s[f"{i:03d}.depth.png"]), *meta["depth_range"]), np.array(meta["K"][i])
    raise KeyError(key)


def _dm(root, **kw):
    base = dict(root=str(root), datasets={"fake": 1.0}, batch_size=3, num_workers=0, epoch_batches=3,
                shuffle_buffer=4, seed=0)
    base.update(kw)
    return ShardDataModule(**base)


def _finished(loader):
    """The loader's batches as a training step sees them: depth made from the handed-over codes."""
    return [finish_depth(b) for b in loader]


def _check_contract(b, B, T, h, w):
    assert b["rgb"].dtype == torch.uint8 and b["rgb"].shape == (B, T, 3, h, w)
    assert b["depth"].dtype == torch.float32 and b["depth"].shape == (B, T, h, w)
    assert b["mask"].dtype == torch.bool and b["mask"].shape == (B, T, h, w)
    assert b["K"].dtype == torch.float32 and b["K"].shape == (B, T, 4)
    assert isinstance(b["key"], list) and len(b["key"]) == B and all(k.startswith("fake/seq_") for k in b["key"])
    assert torch.equal(b["mask"], b["depth"] > 0)
    mean = clip_scale(b["depth"].float(), b["mask"])  # [B] mean valid z per clip
    torch.testing.assert_close(mean, torch.ones(B), atol=2e-3, rtol=0)


def test_image_mode_contract_and_values(shards):
    dm = _dm(shards)
    loader = dm.train_dataloader()
    assert len(loader) == 3
    batches = _finished(loader)
    assert len(batches) == 3
    for b in batches:
        _check_contract(b, 3, 1, 16, 32)
        for i, key in enumerate(b["key"]):
            z, K = _stored(shards, key)
            d = b["depth"][i, 0].float().numpy()
            valid = z > 0
            assert (d > 0).tolist() == valid.tolist()
            ratio = z[valid] / d[valid]  # one scale for the frame
            np.testing.assert_allclose(ratio, ratio.mean(), rtol=2e-3)
            np.testing.assert_allclose(b["K"][i, 0].numpy(), K, rtol=1e-6)


def test_clip_mode_windows_share_T_and_scale(shards):
    dm = _dm(shards, num_frames=(2, 4), epoch_batches=8)
    seen = set()
    for b in _finished(dm.train_dataloader()):
        B, T = b["depth"].shape[:2]
        assert 2 <= T <= 4 and B == 3
        seen.add(T)
        _check_contract(b, 3, T, 16, 32)
        for i, key in enumerate(b["key"]):
            _, seq, start = key.split("/")
            start = int(start)
            assert start % CLIP + T <= CLIP  # the window stays inside one stored clip
            ratios = []
            for t in range(T):
                z, _ = _stored(shards, f"fake/{seq}/{start + t:06d}")
                d = b["depth"][i, t].float().numpy()
                ratios.append(z[z > 0] / d[z > 0])
            r = np.concatenate(ratios)
            np.testing.assert_allclose(r, r.mean(), rtol=2e-3)  # one shared scale for all T frames
    assert len(seen) > 1


def test_augmentation_and_downscale_keep_geometry_exact(shards):
    dm = _dm(shards, resolution=(8, 16), random_resize=(1.1, 1.8), epoch_batches=4)
    for b in _finished(dm.train_dataloader()):
        _check_contract(b, 3, 1, 8, 16)
        for i, key in enumerate(b["key"]):
            z, K = _stored(shards, key)
            Ka = b["K"][i, 0].double()
            sx, sy = Ka[0].item() / K[0], Ka[1].item() / K[1]  # realised per-axis scales (sizes are rounded)
            assert min(sx, sy) > 0.5 * 1.1 - 0.1 and abs(sx - sy) < 0.1  # 16x32 -> 8x16 is 0.5, zoom >= 1.1
            # each output pixel looks along the ray of its continuous source position (exact K) ...
            v, u = np.mgrid[0:8, 0:16].astype(np.float64)
            uc = (u - Ka[2].item()) / Ka[0].item() * K[0] + K[2]
            vc = (v - Ka[3].item()) / Ka[1].item() * K[1] + K[3]
            # ... and holds the depth there: bilinear where the 2x2 source samples are valid and within 5% of
            # each other, else within 5% of the nearest source pixel; valid where that pixel is (exact
            # half-pixel ties round up; the 1e-4 absorbs float32 K, far below the sample spacing)
            row = np.clip(np.floor(vc + 0.5 + 1e-4).astype(int), 0, 15)
            near = z[row, np.clip(np.floor(uc + 0.5 + 1e-4).astype(int), 0, 31)]
            x, y = np.clip(uc, 0, 31), np.clip(vc, 0, 15)
            c0, r0 = np.floor(x).astype(int), np.floor(y).astype(int)
            c1, r1 = np.minimum(c0 + 1, 31), np.minimum(r0 + 1, 15)
            wx, wy = x - c0, y - r0
            quad = np.stack([z[r0, c0], z[r0, c1], z[r1, c0], z[r1, c1]])  # [4, 8, 16]
            bilinear = ((1 - wy) * ((1 - wx) * quad[0] + wx * quad[1]) + wy * ((1 - wx) * quad[2] + wx * quad[3]))
            smooth = (quad.min(0) > 0) & (quad.max(0) - quad.min(0) <= 0.05 * quad.min(0))
            d = b["depth"][i, 0].double()
            np.testing.assert_array_equal(d.numpy() > 0, near > 0)
            scale = bilinear[smooth].mean() / d[torch.from_numpy(smooth)].mean().item()
            np.testing.assert_allclose(d.numpy()[smooth] * scale, bilinear[smooth], rtol=3e-3)
            edge = ~smooth & (near > 0)
            assert np.all(np.abs(d.numpy()[edge] * scale - near[edge]) <= 0.05 * near[edge] * 1.003)
            near = np.where(smooth, bilinear, np.where(near > 0, d.numpy() * scale, 0.0))  # the depth held
            # so depth_to_points of the augmented frame equals the source geometry mapped through the crop
            P = depth_to_points(d * scale, Ka).numpy()
            expect = np.stack([(uc - K[2]) / K[0] * near, (vc - K[3]) / K[1] * near, near], -1)
            np.testing.assert_allclose(P, expect, rtol=3e-3, atol=1e-6)


def _rewrite(root, fn):
    """Rewrite every train shard of ``fake`` through ``fn(sample) -> sample`` (bytes members)."""
    for path in sorted((root / "fake").glob("train-*.tar")):
        samples = list(wds.DataPipeline(wds.SimpleShardList([str(path)]), wds.tarfile_to_samples()))
        with AtomicShardWriter(path) as w:
            for s in samples:
                s = fn({k: v for k, v in s.items() if k != "__url__"})
                w.write(s, json.loads(s["meta.json"])["frame_ids"].__len__())


def test_priors_are_decoded_with_the_clip_scale(tmp_path):
    opts = BuildOptions(clip_len=CLIP, height=16, width=32, shard_frames=8, progress=False)
    build_fake(tmp_path, out=tmp_path / "s", opts=opts, n_seq=2, n_frames=4)

    def add_prior(s):
        meta = json.loads(s["meta.json"])
        dmin, dmax = meta["depth_range"]
        n = len(meta["frame_ids"])
        for i in range(n):
            z = decode_depth(decode_depth_png(s[f"{i:03d}.depth.png"]), dmin, dmax)
            s[f"{i:03d}.prior.png"] = encode_depth_png(encode_depth(2 * z, z > 0, 2 * dmin, 2 * dmax))
        meta["prior"] = {"depth_range": [2 * dmin, 2 * dmax], "nf": [[0.6, 0.3]] * n, "model": "test"}
        s["meta.json"] = json.dumps(meta).encode()
        return s

    _rewrite(tmp_path / "s", add_prior)
    b = finish_depth(next(iter(_dm(tmp_path / "s", num_frames=(2, 2)).train_dataloader())))
    assert b["prior_depth"].dtype == torch.float32 and b["prior_depth"].shape == b["depth"].shape
    assert b["prior_mask"].dtype == torch.bool and torch.equal(b["prior_mask"], b["mask"])
    assert b["prior_nf"].dtype == torch.float32 and b["prior_nf"].shape == (3, 2, 2)
    m = b["mask"]
    ratio = b["prior_depth"][m].float() / b["depth"][m].float()
    torch.testing.assert_close(ratio, torch.full_like(ratio, 2.0), rtol=2e-3, atol=0)  # same clip factor
    # without augmentation or resize the normalised focal stays (up to the pixel-centre convention)
    torch.testing.assert_close(b["prior_nf"], torch.tensor([0.6, 0.3]).expand(3, 2, 2), rtol=1e-6, atol=1e-6)
    ignored = finish_depth(next(iter(_dm(tmp_path / "s", priors="ignore").train_dataloader())))
    assert "prior_depth" not in ignored


def test_corrupt_members_are_skipped_counted_and_logged(tmp_path, caplog):
    opts = BuildOptions(clip_len=CLIP, height=16, width=32, shard_frames=8, progress=False)
    build_fake(tmp_path, out=tmp_path / "s", opts=opts, n_seq=3, n_frames=8)

    def damage(s):
        if s["__key__"] == "seq_0/000000":
            s["001.rgb.jpg"] = b"\xff\xd8 not really a jpeg"
        if s["__key__"] == "seq_1/000004":
            s["002.depth.png"] = s["002.depth.png"][:40]
        return s

    _rewrite(tmp_path / "s", damage)
    truncated = tmp_path / "s" / "fake" / "train-000002.tar"
    truncated.write_bytes(truncated.read_bytes()[:2000])
    SKIPPED.reset()
    with caplog.at_level(logging.WARNING, logger="gcrafter.data.stream"):
        batches = _finished(_dm(tmp_path / "s", num_frames=(CLIP, CLIP), epoch_batches=12).train_dataloader())
    assert len(batches) == 12
    for b in batches:
        assert "seq_0/000000" not in b["key"] and "seq_1/000004" not in b["key"]
    assert SKIPPED.counts["CorruptMember"] >= 2
    assert SKIPPED.counts["tar_error"] >= 1
    assert "skipped sample" in caplog.text and "is not complete" in caplog.text
    assert tuple(batches[-1]["data_skipped"]) == (-1, SKIPPED.total())  # the main process's running count

    # with workers, each batch names its worker and that worker's count: the task sums the latest per worker
    latest: dict[int, int] = {}
    for b in _finished(_dm(tmp_path / "s", num_frames=(CLIP, CLIP), epoch_batches=12, num_workers=2).train_dataloader()):
        worker, count = (int(v) for v in b["data_skipped"])
        assert count >= latest.get(worker, 0)
        latest[worker] = count
    assert sorted(latest) == [0, 1] and sum(latest.values()) >= 3


def test_missing_or_empty_shard_dir_names_path_and_command(tmp_path):
    with pytest.raises(ShardsNotFound, match=r"python -m data_prep synthetic --out") as exc:
        _dm(tmp_path / "nowhere", datasets="synthetic").setup()
    assert str(tmp_path / "nowhere" / "synthetic") in str(exc.value)
    (tmp_path / "root" / "vkitti2").mkdir(parents=True)
    with pytest.raises(ShardsNotFound, match="no train-\\*.tar shards") as exc:
        _dm(tmp_path / "root", datasets="vkitti2").setup()
    assert "python -m data_prep build vkitti2" in str(exc.value)


def test_targets_are_made_after_transfer(shards):
    dm = _dm(shards, num_frames=(2, 2), representation="cuboid")
    b = dm.on_after_batch_transfer(next(iter(dm.train_dataloader())), 0)
    t = b["targets"]
    assert b["rgb"].is_contiguous()
    assert t["pmap"].shape == (3, 2, 3, 16, 32) and t["vae_input"].shape == (3, 2, 5, 16, 32)
    assert t["video"].dtype == torch.float32 and t["video"].min() >= -1 and t["video"].max() <= 1
    dm2 = _dm(shards, num_frames=(2, 2))
    t2 = dm2.on_after_batch_transfer(next(iter(dm2.train_dataloader())), 0)["targets"]
    assert t2["pmap"].shape == (3, 2, 2, 16, 32)


def test_validation_is_fixed_and_falls_back_to_train(shards):
    dm = _dm(shards, num_frames=(1, 3), val_clips=3, val_batch_size=2)
    a = _finished(dm.val_dataloader())
    b = _finished(dm.val_dataloader())
    assert [x["key"] for x in a] == [x["key"] for x in b] == [["fake/seq_0/000000", "fake/seq_0/000004"],
                                                               ["fake/seq_1/000000"]]
    assert a[0]["depth"].shape == (2, 3, 16, 32) and torch.equal(a[0]["depth"], b[0]["depth"])


def test_streams_are_seeded_and_epochs_differ(shards):
    keys = [[b["key"] for b in _dm(shards, epoch_batches=4).train_dataloader()] for _ in range(2)]
    assert keys[0] == keys[1]  # same seed, same stream
    loader = _dm(shards, epoch_batches=4).train_dataloader()
    e1, e2 = [b["key"] for b in loader], [b["key"] for b in loader]
    assert e1 != e2  # the next epoch draws new samples
    assert [b["key"] for b in _dm(shards, epoch_batches=4, seed=1).train_dataloader()] != keys[0]


def test_split_urls_is_disjoint_and_falls_back():
    urls = tuple(f"s{i}" for i in range(8))
    parts = [split_urls(urls, r, 2, w, 2) for r in range(2) for w in range(2)]
    assert sorted(sum(map(list, parts), [])) == sorted(urls) and all(len(p) == 2 for p in parts)
    assert split_urls(urls[:3], 1, 2, 1, 2) == ("s1",)  # fewer shards than ranks x workers: per rank
    assert split_urls(urls[:1], 1, 2, 0, 1) == ("s0",)  # fewer than ranks: shared, independent seeds


def test_worker_processes_deliver_batches(shards):
    dm = _dm(shards, num_workers=2, epoch_batches=4, persistent_workers=False)
    batches = _finished(dm.train_dataloader())
    assert len(batches) == 4
    _check_contract(batches[0], 3, 1, 16, 32)


def test_ensure_synthetic_builds_once(tmp_path):
    folder = ensure_synthetic_shards(tmp_path, sequences=1, frames=2, val_sequences=1, height=24, width=48)
    stamp = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.tar")}
    assert sorted(stamp) == ["train-000000.tar", "val-000000.tar"]
    ensure_synthetic_shards(tmp_path, sequences=1, frames=2, val_sequences=1, height=24, width=48)
    assert {p.name: p.stat().st_mtime_ns for p in folder.glob("*.tar")} == stamp
    dm = ShardDataModule(root=str(tmp_path), datasets={"synthetic": 1}, batch_size=2, num_workers=0,
                         num_frames=(2, 2), epoch_batches=1, resolution=(12, 24))
    b = finish_depth(next(iter(dm.train_dataloader())))
    assert b["depth"].shape == (2, 2, 12, 24) and b["key"][0].startswith("synthetic/scene_0000/")


def test_the_module_builds_synthetic_shards_through_the_given_callable(tmp_path):
    build = functools.partial(ensure_synthetic_shards, sequences=1, frames=2, val_sequences=1, height=24, width=48)
    dm = ShardDataModule(root=str(tmp_path), datasets={"synthetic": 1}, batch_size=1, num_workers=0,
                         num_frames=(2, 2), epoch_batches=1, build_synthetic=build)
    dm.prepare_data()
    assert finish_depth(next(iter(dm.train_dataloader())))["depth"].shape == (1, 2, 24, 48)
    with pytest.raises(ValueError, match="build_synthetic must be a callable"):
        ShardDataModule(root=str(tmp_path), build_synthetic=True)


def test_bad_arguments_name_the_key(shards):
    with pytest.raises(ValueError, match="num_frames"):
        _dm(shards, num_frames=(3, 2))
    with pytest.raises(ValueError, match="representation"):
        _dm(shards, representation="spherical")
    with pytest.raises(ValueError, match="datasets.fake"):
        _dm(shards, datasets={"fake": 0})
    with pytest.raises(ValueError, match="random_resize"):
        _dm(shards, random_resize=(0.5, 1.0)).train_dataloader()


KEYS = ("rgb", "depth", "mask", "K")


def _same(a, b):
    return a["key"] == b["key"] and all(torch.equal(a[k], b[k]) for k in KEYS)


@pytest.mark.parametrize("mode", ["image", "clip"])
def test_worker_batches_do_not_depend_on_loader_settings_and_stay_intact_when_kept(shards, mode):
    nf = (1, 1) if mode == "image" else (2, 4)
    kw = dict(num_frames=nf, num_workers=2, epoch_batches=10, pin_memory=False)
    kept = _finished(_dm(shards, persistent_workers=False, prefetch_factor=2, **kw).train_dataloader())
    other = _finished(_dm(shards, persistent_workers=True, prefetch_factor=4, **kw).train_dataloader())
    assert len(kept) == len(other) == 10
    assert all(_same(a, b) for a, b in zip(kept, other))  # the consumer kept every batch while workers went on
    for b in kept:
        assert b["rgb"].shape[2] == 3 and b["rgb"].stride()[-1] != 1  # the channels-last view


def test_persistent_workers_give_the_same_batches_every_run_and_new_ones_every_epoch(shards):
    loaders = [_dm(shards, num_frames=(2, 4), num_workers=2, epoch_batches=6, persistent_workers=True,
                   pin_memory=False).train_dataloader() for _ in range(2)]
    epochs = []
    for _ in range(3):
        got, want = _finished(loaders[0]), _finished(loaders[1])
        assert len(got) == 6 and all(_same(a, b) for a, b in zip(got, want))
        epochs.append([b["key"] for b in got])
    assert epochs[0] != epochs[1] != epochs[2]


def test_a_broken_clip_without_replacement_shrinks_the_batch(shards):
    url = sorted(str(p) for p in (shards / "fake").glob("train-*.tar"))[0]
    good = next(iter(tar_samples([{"url": url}], lambda e: True)))
    broken = {k: v for k, v in good.items() if not k.endswith("depth.png")}  # no depth members
    batch = finish_depth(_Filler(None, "ignore").fill([_Job(good, [0, 1], 1.0), _Job(broken, [0, 1], 1.0)], None, 2))
    assert batch["depth"].shape[:2] == (1, 2) and batch["rgb"].shape[:2] == (1, 2) and len(batch["key"]) == 1


def _first_sample(root):
    url = sorted(str(p) for p in (root / "fake").glob("train-*.tar"))[0]
    return next(iter(tar_samples([{"url": url}], lambda e: True)))


def test_clips_stored_at_different_sizes_share_a_batch(shards, tmp_path):
    other = tmp_path / "other"  # the same scenes stored at 20x40 instead of 16x32
    build_fake(tmp_path, out=other, opts=BuildOptions(clip_len=CLIP, height=20, width=40, shard_frames=8,
                                                      progress=False), n_seq=1, n_frames=8, height=24, width=40)
    a, b = _first_sample(shards), _first_sample(other)
    filler = _Filler((16, 32), "ignore")
    raw = filler.fill([_Job(a, [0, 1], 1.0), _Job(b, [0, 1], 1.3)], None, 2)
    assert isinstance(raw["depth_codes"]["depth"], list)  # codes of two stored sizes go over as a list
    assert [c.shape for c in raw["depth_codes"]["depth"]] == [(2, 16, 32), (2, 20, 40)]
    batch = finish_depth(raw)
    _check_contract(batch, 2, 2, 16, 32)
    uniform = finish_depth(filler.fill([_Job(a, [0, 1], 1.0), _Job(a, [0, 1], 1.0)], None, 2))
    assert torch.equal(batch["depth"][0], uniform["depth"][0])  # one clip decodes the same in either batch


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_depth_is_made_the_same_on_the_gpu(shards):
    raw = _Filler((12, 24), "ignore").fill([_Job(_first_sample(shards), [0, 1, 2], 1.4)], None, 3)
    on_gpu = finish_depth(_to(raw, "cuda"))
    on_cpu = finish_depth(raw)
    torch.testing.assert_close(on_gpu["depth"].cpu(), on_cpu["depth"], rtol=1e-6, atol=1e-6)
    assert torch.equal(on_gpu["mask"].cpu(), on_cpu["mask"])


def _to(batch, device):
    """A copy of a handed-over batch with its tensors on ``device`` (what Lightning's transfer does)."""
    return move_data_to_device(dict(batch), device)


def test_finished_depth_is_the_codec_table_through_the_resample_rule(shards):
    s = _first_sample(shards)
    meta = json.loads(member_bytes(s["meta.json"]))
    got = decode_window(s, [0, 1], (12, 24), zoom=1.4)  # codes -> finish_depth, on the CPU
    crop = zoom_crop(meta["height"], meta["width"], 12, 24, 1.4)
    want = np.stack([resample_depth(decode_depth(decode_depth_png(member_bytes(s[f"{i:03d}.depth.png"])),
                                                 *meta["depth_range"]), crop) for i in (0, 1)])  # [2, 12, 24]
    np.testing.assert_array_equal(got["mask"][0].numpy(), want > 0)
    scale = want[want > 0].astype(np.float64).mean()  # the clip's shared scale
    np.testing.assert_allclose(got["depth"][0].numpy() * scale, want, rtol=1e-6)


def test_validation_sources_take_turns(shards):
    """With limit_val_batches cutting the fixed set short, every dataset is still validated on."""
    from gcrafter.data.stream import Source, ValStream

    urls = sorted(str(p) for p in (shards / "fake").glob("train-*.tar"))
    first, second = Source("a", tuple(urls[:2])), Source("b", tuple(urls[2:]))
    alone = {src.name: [b["key"][0] for b in ValStream([src], num_frames=2, clips=2)] for src in (first, second)}
    both = [b["key"][0] for b in ValStream([first, second], num_frames=2, clips=2)]
    assert len(alone["a"]) == len(alone["b"]) == 2 and not set(alone["a"]) & set(alone["b"])
    assert both == [alone["a"][0], alone["b"][0], alone["a"][1], alone["b"][1]]


def test_validation_counts_the_clips_it_passes_over(shards, caplog):
    from gcrafter.data.stream import Source, ValStream

    urls = tuple(sorted(str(p) for p in (shards / "fake").glob("train-*.tar")))
    with caplog.at_level(logging.WARNING, logger="gcrafter.data.stream"):
        batches = list(ValStream([Source("fake", urls)], num_frames=5, clips=2))  # the clips hold 4 frames
    assert batches == []
    assert any("passed over" in r.message and "shorter than its 5 frames" in r.message for r in caplog.records)


@pytest.mark.parametrize("manifest_video", [True, False])
def test_clip_mode_leaves_out_image_datasets_by_manifest_or_meta(tmp_path, manifest_video):
    """Our manifests say ``video``; shards from other tools may only carry the schema's meta.json ``video``."""
    opts = BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, progress=False)
    build_fake(tmp_path / "v", out=tmp_path / "shards", opts=opts, n_seq=2, n_frames=8, height=24, width=40)
    build_fake(tmp_path / "i", out=tmp_path / "img", opts=opts, n_seq=2, n_frames=8, height=24, width=40,
               video=False)
    (tmp_path / "img" / "fake").rename(tmp_path / "shards" / "stills")
    if not manifest_video:  # as a third-party writer following the schema would leave it
        for name in ("fake", "stills"):
            path = tmp_path / "shards" / name / "manifest.json"
            manifest = json.loads(path.read_text())
            del manifest["video"]
            path.write_text(json.dumps(manifest))
    dm = _dm(tmp_path / "shards", datasets={"fake": 1.0, "stills": 1.0}, num_frames=(2, 2))
    dm.setup("fit")
    assert [s.name for s in dm.train_sources] == ["fake"]


class _Probe(L.LightningModule):
    """Takes the batches, trains one number."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(()))

    def training_step(self, batch, batch_idx):
        return (self.w - 1) ** 2

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_persistent_workers_stop_when_the_fit_ends(shards):
    before = set(mp.active_children())  # workers other tests' loaders still hold
    dm = _dm(shards, num_workers=1, epoch_batches=2, persistent_workers=True)
    trainer = L.Trainer(max_steps=3, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(_Probe(), datamodule=dm)  # 2 epochs: the persistent worker serves both
    assert trainer.global_step == 3
    assert set(mp.active_children()) <= before  # not left running for the next job of a multirun to fork
