"""The shard index cache: revisits rebuild the same samples without walking tar headers; changed or
corrupt shards are walked again; the bound holds; training batches do not depend on the cache."""

from __future__ import annotations

import os

import pytest
import torch

import gcrafter.data.tario as tario
from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.decode import sample_meta
from gcrafter.data.shard_index import ShardIndexCache
from gcrafter.data.tario import LazyMember, member_bytes, tar_samples
from tests.data_fixtures import fake_clip_shards


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return fake_clip_shards(tmp_path_factory.mktemp("index"), n_seq=3)  # 3 shards of two 4-frame clips


def _urls(root):
    return sorted(str(p) for p in (root / "fake").glob("train-*.tar"))


def _read(urls, cache, errors=None):
    """Every sample as ``{suffix: bytes}`` (members read), via ``tar_samples``."""
    def handler(exc):
        if errors is not None:
            errors.append(exc)
        return True

    out = []
    for s in tar_samples([{"url": u} for u in urls], handler, index_cache=cache):
        out.append({k: (v if k.startswith("__") else member_bytes(v)) for k, v in s.items()})
    return out


def _count_walks(monkeypatch) -> list:
    walks = []
    real = tario.iter_tar_members

    def counting(stream, lazy=False):
        walks.append(stream.name)
        return real(stream, lazy)

    monkeypatch.setattr(tario, "iter_tar_members", counting)
    return walks


def test_revisits_rebuild_identical_samples_without_walking(shards, monkeypatch):
    urls = _urls(shards)
    walks = _count_walks(monkeypatch)
    cache = ShardIndexCache()
    first = _read(urls, cache)
    assert len(walks) == len(urls) and len(cache) == len(urls) and cache.misses == len(urls)
    second = _read(urls, cache)
    assert len(walks) == len(urls)  # no header walk on the revisit
    assert cache.hits == len(urls)
    assert second == first  # same keys, urls, suffixes and member bytes
    assert first == _read(urls, None)  # and the same as the uncached reader
    lazy = next(iter(tar_samples([{"url": urls[0]}], lambda e: True, index_cache=cache)))
    assert isinstance(lazy["000.rgb.jpg"], LazyMember) and isinstance(lazy["meta.json"], bytes)


def test_meta_is_parsed_once_for_revisited_samples(shards):
    cache = ShardIndexCache()
    url = _urls(shards)[0]
    _read([url], cache)  # only a shard walked to its end is kept
    a = next(iter(tar_samples([{"url": url}], lambda e: True, index_cache=cache)))
    b = next(iter(tar_samples([{"url": url}], lambda e: True, index_cache=cache)))
    assert a is not b and a["meta.json"] is b["meta.json"]
    assert sample_meta(a) is sample_meta(b)  # memoised on the bytes


def test_a_rewritten_shard_is_walked_again(shards, tmp_path, monkeypatch):
    root = tmp_path / "copy"
    (root / "fake").mkdir(parents=True)
    src = _urls(shards)[0]
    dst = root / "fake" / "train-000000.tar"
    dst.write_bytes(open(src, "rb").read())
    cache = ShardIndexCache()
    before = _read([str(dst)], cache)
    other = open(_urls(shards)[1], "rb").read()  # a different shard's content under the same name
    dst.write_bytes(other)
    os.utime(dst, ns=(1, 1))  # a new mtime even on coarse-clock filesystems
    walks = _count_walks(monkeypatch)
    after = _read([str(dst)], cache)
    assert len(walks) == 1 and after != before
    assert [s["__key__"] for s in after] == [s["__key__"] for s in _read([_urls(shards)[1]], None)]


def test_a_truncated_shard_is_never_cached_and_reports_every_visit(shards, tmp_path):
    data = open(_urls(shards)[0], "rb").read()
    bad = tmp_path / "train-000000.tar"
    bad.write_bytes(data[: len(data) // 2 + 100])  # cut inside a member
    cache, errors = ShardIndexCache(), []
    first = _read([str(bad)], cache, errors)
    second = _read([str(bad)], cache, errors)
    assert len(errors) == 2 and len(cache) == 0
    assert first == second  # the complete samples before the cut, both times


def test_bound_evicts_least_recently_used_and_zero_turns_it_off(shards, monkeypatch):
    urls = _urls(shards)
    members = sum(len(s) - 2 for s in _read(urls[:1], None))  # members of the first shard
    cache = ShardIndexCache(max_members=members)
    _read(urls[:2], cache)
    assert len(cache) == 1  # the second shard's layout pushed out the first's
    walks = _count_walks(monkeypatch)
    _read(urls[1:2], cache)
    assert walks == []  # the most recent one stayed
    off = ShardIndexCache(max_members=0)
    _read(urls, off)
    _read(urls, off)
    assert len(walks) == 2 * len(urls) and len(off) == 0 and not off.enabled


def _batches(root, **kw):
    dm = ShardDataModule(root=str(root), datasets={"fake": 1.0}, batch_size=3, num_workers=0, epoch_batches=6,
                         shuffle_buffer=4, seed=3, **kw)
    return list(dm.train_dataloader())


@pytest.mark.parametrize("mode", ["image", "clip"])
def test_training_batches_do_not_depend_on_the_cache(shards, mode):
    kw = {"num_frames": (1, 1)} if mode == "image" else {"num_frames": (2, 4)}
    cached, uncached = _batches(shards, **kw), _batches(shards, index_cache_members=0, **kw)
    assert len(cached) == len(uncached) == 6
    for a, b in zip(cached, uncached):
        assert a["key"] == b["key"]
        for k in ("rgb", "depth", "mask", "K"):
            assert torch.equal(a[k], b[k]), k


def test_negative_bound_names_the_key(shards):
    with pytest.raises(ValueError, match="index_cache_members"):
        _batches(shards, index_cache_members=-1)


def test_cache_survives_epochs_in_one_process(shards, monkeypatch):
    walks = _count_walks(monkeypatch)
    dm = ShardDataModule(root=str(shards), datasets={"fake": 1.0}, batch_size=3, num_workers=0, epoch_batches=8,
                         shuffle_buffer=4, seed=0)
    loader = dm.train_dataloader()
    for _ in range(3):
        for _ in loader:
            pass
    assert 0 < len(walks) <= len(_urls(shards))  # each shard walked once over three epochs
