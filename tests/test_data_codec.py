"""Shard schema v1: depth codec, member encoding, writer, manifest."""

from __future__ import annotations

import hashlib
import json
import math
import tarfile

import numpy as np
import pytest
import webdataset as wds

from data_prep.readers.base import RawFrame
from data_prep.shards.codec import (
    META_KEYS,
    CorruptMember,
    clip_key,
    decode_depth,
    decode_depth_png,
    decode_meta,
    decode_rgb_jpeg,
    depth_range,
    encode_depth,
    encode_depth_png,
    encode_meta,
    encode_rgb_jpeg,
    validate_meta,
)
from data_prep.shards.manifest import read_manifest, write_manifest
from data_prep.shards.writer import AtomicShardWriter, ClipRecord, encode_clip


def test_depth_codec_precision_over_range():
    rng = np.random.default_rng(0)
    z = np.exp(rng.uniform(np.log(0.1), np.log(1000.0), (64, 64))).astype(np.float32)
    z[0, 0], z[0, 1] = 0.1, 1000.0
    mask = rng.random((64, 64)) > 0.2
    mask[0, :2] = True
    dmin, dmax = depth_range(z, mask)
    assert (dmin, dmax) == (pytest.approx(0.1), pytest.approx(1000.0))
    codes = encode_depth(z, mask, dmin, dmax)
    assert codes.dtype == np.uint16
    assert (codes[~mask] == 0).all() and (codes[mask] >= 1).all()
    back = decode_depth(decode_depth_png(encode_depth_png(codes)), dmin, dmax)
    rel = np.abs(back[mask] / z[mask] - 1)
    assert rel.max() < 2e-4
    assert (back[~mask] == 0).all()


def test_depth_codec_formula_and_extremes():
    dmin, dmax = 0.5, 80.0
    codes = np.array([[0, 1, 65535, 32768]], np.uint16)
    z = decode_depth(codes, dmin, dmax)
    expect = dmin * np.exp((codes.astype(np.float64) - 1) / 65534 * np.log(dmax / dmin))
    assert z[0, 0] == 0
    np.testing.assert_allclose(z[0, 1:], expect[0, 1:], rtol=2e-6)
    # constant depth: dmin == dmax, every valid pixel gets code 1 and decodes exactly
    flat = np.full((4, 4), 3.25, np.float32)
    m = np.ones((4, 4), bool)
    c = encode_depth(flat, m, 3.25, 3.25)
    assert (c == 1).all() and (decode_depth(c, 3.25, 3.25) == np.float32(3.25)).all()
    # non-finite and non-positive depths are invalid whatever the mask says
    bad = np.array([[np.nan, np.inf, -1.0, 0.0]], np.float32)
    assert (encode_depth(bad, np.ones_like(bad, bool), 1.0, 2.0) == 0).all()
    with pytest.raises(ValueError, match="depth_range"):
        encode_depth(flat, m, 0.0, 1.0)


def test_image_members_roundtrip_and_errors():
    rgb = np.random.default_rng(1).integers(0, 255, (16, 24, 3), dtype=np.uint8)
    back = decode_rgb_jpeg(encode_rgb_jpeg(rgb))
    assert back.shape == rgb.shape and back.dtype == np.uint8
    smooth = np.tile(np.arange(24, dtype=np.uint8)[None, :, None] * 10, (16, 1, 3))
    assert np.abs(decode_rgb_jpeg(encode_rgb_jpeg(smooth)).astype(int) - smooth).max() <= 4  # channel order kept
    with pytest.raises(CorruptMember):
        decode_rgb_jpeg(b"not a jpeg")
    with pytest.raises(CorruptMember, match="16-bit"):
        decode_depth_png(encode_rgb_jpeg(rgb))


def test_keys_and_meta_validation():
    assert clip_key("alley_1/left", 7) == "alley_1/left/000007"
    for bad in ("a.b", "", "/x", "x/"):
        with pytest.raises(ValueError, match="__key__"):
            clip_key(bad, 0)
    meta = {"schema": 1, "dataset": "d", "sequence": "s", "frame_ids": [0], "height": 2, "width": 2,
            "K": [[1, 1, 0.5, 0.5]], "metric": True, "depth_range": [1.0, 2.0], "video": True}
    validate_meta(meta)
    for key in META_KEYS:
        broken = {k: v for k, v in meta.items() if k != key}
        with pytest.raises(ValueError, match=repr(key)):
            validate_meta(broken)
    with pytest.raises(CorruptMember, match="meta.json"):
        decode_meta(b"{", "x/meta.json")


def _clip(n=3, h=8, w=12, start=0):
    frames = []
    for i in range(n):
        z = np.full((h, w), 1.0 + i, np.float32)
        z[:, -1] = 5.0
        mask = np.ones((h, w), bool)
        mask[0, 0] = False
        rgb = np.full((h, w, 3), 40 * i, np.uint8)
        frames.append(RawFrame(rgb=rgb, depth=z, mask=mask, K=np.array([10.0, 11.0, 5.5, 3.5]), frame_id=i))
    return ClipRecord("toy", "scene/cam", start, list(range(10, 10 + n)), frames, metric=False, video=True)


def test_encode_clip_members_and_meta():
    sample = encode_clip(_clip())
    assert sample["__key__"] == "scene/cam/000000"
    assert sorted(k for k in sample if k != "__key__") == [
        "000.depth.png", "000.rgb.jpg", "001.depth.png", "001.rgb.jpg", "002.depth.png", "002.rgb.jpg", "meta.json"]
    meta = json.loads(sample["meta.json"])
    assert set(meta) == set(META_KEYS)
    assert meta["frame_ids"] == [10, 11, 12] and meta["K"][1] == [10.0, 11.0, 5.5, 3.5]
    assert meta["depth_range"] == [1.0, 5.0] and meta["metric"] is False and meta["video"] is True
    assert (meta["height"], meta["width"]) == (8, 12)
    z = decode_depth(decode_depth_png(sample["001.depth.png"]), *meta["depth_range"])
    assert z[0, 0] == 0 and z[1, 1] == pytest.approx(2.0, rel=2e-4) and z[3, -1] == pytest.approx(5.0, rel=2e-4)


def test_atomic_writer_reproducible_and_readable_by_webdataset(tmp_path):
    shas = []
    for name in ("a.tar", "b.tar"):
        with AtomicShardWriter(tmp_path / name) as w:
            for start in (0, 3):
                w.write(encode_clip(_clip(start=start)), 3)
        assert w.record["samples"] == 2 and w.record["frames"] == 6
        assert w.record["sha256"] == hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
        shas.append(w.record["sha256"])
    assert shas[0] == shas[1]  # fixed mtime: byte-identical
    assert not list(tmp_path.glob(".*tmp*"))
    with tarfile.open(tmp_path / "a.tar") as tf:
        assert all(m.mtime == 0 for m in tf.getmembers())
    samples = list(wds.DataPipeline(wds.SimpleShardList([str(tmp_path / "a.tar")]), wds.tarfile_to_samples()))
    assert [s["__key__"] for s in samples] == ["scene/cam/000000", "scene/cam/000003"]
    assert json.loads(samples[1]["meta.json"])["sequence"] == "scene/cam"


def test_atomic_writer_aborts_on_error(tmp_path):
    with pytest.raises(RuntimeError):
        with AtomicShardWriter(tmp_path / "x.tar") as w:
            w.write(encode_clip(_clip()), 3)
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_manifest_contents_and_split_merge(tmp_path):
    rec = [{"name": "train-000000.tar", "samples": 2, "frames": 6, "bytes": 100, "sha256": "ab"}]
    args = {"dataset": "toy", "split": "train", "clip_len": 150}
    write_manifest(tmp_path, dataset="toy", split="train", build_args=args, shards=rec,
                   skipped={"CorruptFrame": 2, "empty_mask": 1}, video=True, metric=False, height=320, width=640)
    val = [{"name": "val-000000.tar", "samples": 1, "frames": 3, "bytes": 50, "sha256": "cd"}]
    m = write_manifest(tmp_path, dataset="toy", split="val", build_args={**args, "split": "val"}, shards=val,
                       skipped={}, video=True, metric=False, height=320, width=640)
    assert m == read_manifest(tmp_path)
    assert m["schema"] == 1 and m["dataset"] == "toy" and m["metric"] is False
    assert [s["name"] for s in m["shards"]] == ["train-000000.tar", "val-000000.tar"]
    assert set(m["shards"][0]) == {"name", "split", "samples", "frames", "bytes", "sha256"}
    assert m["totals"] == {"shards": 2, "samples": 3, "frames": 9, "bytes": 150}
    assert m["skipped"] == {"total": 3, "reasons": {"CorruptFrame": 2, "empty_mask": 1}}
    assert m["splits"]["train"]["totals"]["frames"] == 6 and m["splits"]["val"]["skipped"]["total"] == 0


def test_meta_refuses_impossible_intrinsics_and_non_json_numbers():
    meta = {"schema": 1, "dataset": "d", "sequence": "s", "frame_ids": [0, 1], "height": 2, "width": 2,
            "K": [[1, 1, 0.5, 0.5], [1, 1, 0.5, 0.5]], "metric": True, "depth_range": [1.0, 2.0], "video": True}
    for bad in ([math.nan, 1, 0.5, 0.5], [1, math.inf, 0.5, 0.5], [0, 0, 0.5, 0.5], [1, 1, math.nan, 0.5]):
        broken = {**meta, "K": [meta["K"][0], bad]}
        with pytest.raises(ValueError, match="'K' of frame 1"):
            encode_meta(broken)
        with pytest.raises(CorruptMember, match="'K' of frame 1"):  # a shard written before the check
            decode_meta(json.dumps(broken).encode(), "x/meta.json")
    with pytest.raises(ValueError, match="depth_range"):
        validate_meta({**meta, "depth_range": [1.0, math.inf]})
    with pytest.raises(ValueError, match="strict JSON"):  # an extra key: never written as NaN
        encode_meta({**meta, "poses": [[math.nan]]})
