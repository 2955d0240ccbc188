"""Shard reading through the member index: samples equal webdataset's, members are read lazily and checked
against their CRC-32, stale or missing indexes are named or fall back, and ``data_prep index`` writes them."""

from __future__ import annotations

import json
import logging
import shutil

import pytest
import webdataset as wds

from data_prep.__main__ import main as data_prep_main
from gcrafter.data.codec import CorruptMember
from gcrafter.data.tario import LazyMember, build_index, index_path, member_bytes, tar_samples
from tests.data_fixtures import fake_clip_shards


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return fake_clip_shards(tmp_path_factory.mktemp("tario"), n_seq=2)  # 2 shards of two 4-frame clips


def _urls(root):
    return sorted(str(p) for p in (root / "fake").glob("*.tar"))


def _read(urls, errors=None):
    """Every sample as ``{suffix: bytes}`` (members read) via ``tar_samples``; errors collected."""
    def handler(exc):
        if errors is not None:
            errors.append(exc)
        return True

    return [{k: (v if k.startswith("__") else member_bytes(v)) for k, v in s.items()}
            for s in tar_samples([{"url": u} for u in urls], handler)]


def _reference(urls):
    return [{k: v for k, v in s.items() if k in ("__key__", "__url__") or not k.startswith("__")}
            for s in wds.DataPipeline(wds.SimpleShardList(urls), wds.tarfile_to_samples())]


def test_built_shards_have_an_index_and_read_like_webdataset(shards):
    urls = _urls(shards)
    assert all(index_path(u).exists() for u in urls)
    assert _read(urls) == _reference(urls)  # same keys, urls, suffixes and bytes
    lazy = next(iter(tar_samples([{"url": urls[0]}], lambda e: True)))
    assert isinstance(lazy["000.rgb.jpg"], LazyMember) and isinstance(lazy["meta.json"], bytes)
    index = json.loads(index_path(urls[0]).read_text())
    assert index == build_index(urls[0]) and index["shard"] == "train-000000.tar"


def test_a_damaged_member_is_named_and_only_its_sample_is_lost(shards, tmp_path):
    src = _urls(shards)[0]
    bad = tmp_path / "train-000000.tar"
    shutil.copy(src, bad)
    shutil.copy(index_path(src), index_path(bad))
    index = json.loads(index_path(bad).read_text())
    key, members = index["samples"][0]
    suffix, offset, size, _ = next(m for m in members if m[0] == "001.rgb.jpg")
    with open(bad, "r+b") as f:  # flip one byte inside a frame: same size, different content
        f.seek(offset + size // 2)
        byte = f.read(1)
        f.seek(offset + size // 2)
        f.write(bytes([byte[0] ^ 0xFF]))
    samples = list(tar_samples([{"url": str(bad)}], lambda e: True))
    assert len(samples) == 2
    member_bytes(samples[0]["000.rgb.jpg"])  # the intact members still read
    with pytest.raises(CorruptMember, match=rf"{bad}: member {key}.001.rgb.jpg .*CRC-32"):
        member_bytes(samples[0]["001.rgb.jpg"])
    meta_offset = next(m for m in members if m[0] == "meta.json")[1]
    with open(bad, "r+b") as f:
        f.seek(meta_offset)
        f.write(b"X")
    errors = []
    assert [s["__key__"] for s in _read([str(bad)], errors)] == [index["samples"][1][0]]  # the other sample
    assert len(errors) == 1 and "meta.json" in str(errors[0]) and str(bad) in errors[0].args


def test_a_stale_index_is_named_and_a_missing_one_falls_back(shards, tmp_path, caplog):
    src = _urls(shards)[0]
    stale = tmp_path / "train-000000.tar"
    stale.write_bytes(open(src, "rb").read() + b"\0" * 1024)  # rewritten: another size
    shutil.copy(index_path(src), index_path(stale))
    errors = []
    assert _read([str(stale)], errors) == [] and len(errors) == 1
    assert "does not describe" in str(errors[0]) and str(index_path(stale)) in str(errors[0])
    index_path(stale).unlink()
    with caplog.at_level(logging.WARNING, logger="gcrafter.data.tario"):
        plain = _read([str(stale)])
        _read([str(stale)])
    assert [s["__key__"] for s in plain] == [s["__key__"] for s in _reference([src])]
    assert sum("has no member index" in r.message for r in caplog.records) == 1  # once per shard


def test_a_truncated_shard_reports_each_visit_and_keeps_the_complete_samples(shards, tmp_path):
    data = open(_urls(shards)[0], "rb").read()
    bad = tmp_path / "train-000000.tar"
    bad.write_bytes(data[: len(data) // 2 + 100])  # cut inside a member, no index: webdataset's reader
    errors = []
    first, second = _read([str(bad)], errors), _read([str(bad)], errors)
    assert len(errors) == 2 and first == second and len(first) >= 1


def test_data_prep_index_writes_missing_and_stale_indexes(shards, tmp_path, capsys):
    folder = tmp_path / "fake"
    shutil.copytree(shards / "fake", folder)
    urls = _urls(tmp_path)
    index_path(urls[0]).unlink()
    index_path(urls[1]).write_text('{"schema": 1, "bytes": 3}')
    assert data_prep_main(["index", str(folder)]) == 0
    assert "2 written, 0 already current" in capsys.readouterr().out
    assert _read(urls) == _reference(urls)
    assert data_prep_main(["index", str(tmp_path)]) == 0
    assert "0 written, 2 already current" in capsys.readouterr().out


def _rewrite(src, dst, edit):
    """Copy tar ``src`` to ``dst`` with ``edit(name, bytes) -> bytes`` applied to every file member."""
    import io
    import tarfile

    with tarfile.open(src) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar.getmembers() if m.isfile()]
    out = io.BytesIO()
    with tarfile.open(fileobj=out, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for m, data in members:
            data = edit(m.name, data)
            m.size = len(data)
            tar.addfile(m, io.BytesIO(data))
    dst.write_bytes(out.getvalue())


def test_the_index_records_which_images_are_complete_and_decoding_trusts_it(shards, tmp_path, monkeypatch):
    from gcrafter.data import codec
    from gcrafter.data.decode import decode_window
    from gcrafter.data.tario import known_complete, write_index

    cut = tmp_path / "train-000000.tar"
    target = "000.rgb.jpg"
    _rewrite(_urls(shards)[0], cut, lambda name, b: b[: len(b) // 2] if name.endswith("/000000." + target) else b)
    write_index(cut)
    index = json.loads(index_path(cut).read_text())
    assert index["images"] == "checked"
    assert list(index["incomplete"]) == [f"{index['samples'][0][0]}.{target}"]
    assert "truncated" in next(iter(index["incomplete"].values()))
    first, second = list(tar_samples([{"url": str(cut)}], lambda e: True))[:2]
    assert not known_complete(first[target]) and known_complete(first["000.depth.png"])
    assert all(known_complete(second[k]) for k in second if k.endswith((".jpg", ".png")))
    assert not known_complete(b"bytes of a shard read whole")

    calls = []
    real = codec.check_image_bytes
    monkeypatch.setattr(codec, "check_image_bytes", lambda data: calls.append(len(data)) or real(data))
    decode_window(second, [0, 1])  # complete and CRC-checked: the structure is not walked again
    assert calls == []
    with pytest.raises(CorruptMember, match="RGB JPEG .* not complete: .*truncated"):
        decode_window(first, [0])  # the member the index found incomplete is still checked, and refused
    assert len(calls) == 1


def test_an_index_without_the_image_check_leaves_every_image_to_be_checked(shards, tmp_path):
    from gcrafter.data.tario import known_complete

    old = tmp_path / "train-000000.tar"
    shutil.copy(_urls(shards)[0], old)
    index = build_index(old)
    del index["images"], index["incomplete"]  # as written before the image check
    index_path(old).write_text(json.dumps(index))
    sample = next(iter(tar_samples([{"url": str(old)}], lambda e: True)))
    assert isinstance(sample["000.rgb.jpg"], LazyMember) and not known_complete(sample["000.rgb.jpg"])


def test_data_prep_index_refuses_a_shard_cut_short_at_a_sample_boundary(shards, tmp_path, capsys):
    import tarfile

    folder = tmp_path / "fake"
    shutil.copytree(shards / "fake", folder)
    short, whole = _urls(tmp_path)
    for url in (short, whole):
        index_path(url).unlink()  # copies without their indexes
    members = tarfile.open(short).getmembers()
    second = next(m.name.split(".")[0] for m in members if m.name.split(".")[0] != members[0].name.split(".")[0])
    cut = min(m.offset for m in members if m.name.split(".")[0] == second)
    data = open(short, "rb").read()
    open(short, "wb").write(data[:cut])  # a valid tar holding only the first sample
    assert len(_reference([short])) == 1
    assert data_prep_main(["index", str(folder)]) == 1
    captured = capsys.readouterr()
    assert f"{short}: not indexed: {cut} bytes, its manifest.json record {len(data)}" in captured.err
    assert "1 written, 0 already current, 1 unreadable" in captured.out
    assert not index_path(short).exists() and index_path(whole).exists()  # never read as if whole
