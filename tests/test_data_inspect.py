"""``data_prep inspect``: statistics of shard sets and the contact sheet."""

from __future__ import annotations

import json

import cv2

from data_prep.__main__ import main as data_prep_main
from data_prep.build import BuildOptions
from gcrafter.data.tario import index_path
from tests.data_fixtures import build_fake


def test_inspect_root_prints_stats_and_writes_sheet(tmp_path, capsys):
    build_fake(tmp_path, n_seq=2, n_frames=6, corrupt={(0, 1): ValueError("bad")})
    sheet = tmp_path / "sheet.png"
    assert data_prep_main(["inspect", str(tmp_path / "shards"), "--sheet", str(sheet), "--samples", "3"]) == 0
    out = capsys.readouterr().out
    assert "== fake" in out and "train: 2 shards, 5 samples, 11 frames" in out
    assert "16x32 (5 samples)" in out and "fx px" in out and "{'CorruptFrame': 0" not in out
    assert "skipped frames at build  1 {'ValueError': 1}" in out
    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[1] == 3 * 480 and img.shape[0] > 3 * 200
    assert img.std() > 10  # not blank


def test_inspect_missing_path_is_an_error(tmp_path, capsys):
    assert data_prep_main(["inspect", str(tmp_path)]) == 2
    assert "python -m data_prep synthetic --out" in capsys.readouterr().err


def _rewrite_member(tar_path, name: str, data: bytes) -> None:
    """Rewrite a shard with member ``name`` replaced by ``data`` (a plain tar: no member index)."""
    import io
    import tarfile

    with tarfile.open(tar_path) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar.getmembers() if m.isfile()]
    with tarfile.open(tar_path, "w") as tar:
        for m, payload in members:
            payload = data if m.name == name else payload
            m.size = len(payload)
            tar.addfile(m, io.BytesIO(payload))
    index_path(tar_path).unlink(missing_ok=True)


def test_inspect_names_unreadable_shards_and_members_and_draws_the_readable(tmp_path, capsys):
    opts = BuildOptions(clip_len=4, height=16, width=32, shard_frames=4, progress=False)
    build_fake(tmp_path, opts=opts, n_seq=3, n_frames=4)  # 3 shards, one 4-frame clip each
    folder = tmp_path / "shards" / "fake"
    shards = sorted(folder.glob("train-*.tar"))
    assert len(shards) == 3
    _rewrite_member(shards[0], "seq_0/000000.000.rgb.jpg", b"\xff\xd8 not a jpeg")  # decodes to nothing
    index = json.loads(index_path(shards[1]).read_text())
    key, members = index["samples"][0]
    offset, size = next((m[1], m[2]) for m in members if m[0] == "002.depth.png")
    with open(shards[1], "r+b") as f:  # damage a frame that the sheet does not draw (found by --verify)
        f.seek(offset + size // 2)
        f.write(b"\0\0\0\0")
    (folder / "train-000009.tar").write_bytes(b"\x00garbage" * 100)  # not a tar at all
    sheet = tmp_path / "sheet.png"
    rc = data_prep_main(["inspect", str(folder), "--sheet", str(sheet), "--samples", "3", "--verify"])
    out = capsys.readouterr().out
    assert rc == 0
    assert f"unreadable: {shards[0]} seq_0/000000.000.rgb.jpg: CorruptMember" in out
    assert f"unreadable: {shards[1]} {key}.002.depth.png: CorruptMember" in out and "CRC-32" in out
    assert f"unreadable: {folder / 'train-000009.tar'}:" in out
    img = cv2.imread(str(sheet))
    assert img is not None and img.std() > 10
    assert img.shape[0] < 3 * 200  # only the readable samples' rows: seq_1 and seq_2 (the first is skipped)
    assert data_prep_main(["inspect", str(folder), "--sheet", str(sheet), "--samples", "3"]) == 0
    out = capsys.readouterr().out  # without --verify: the drawn frame's JPEG and the bad shard are still named
    assert "seq_0/000000.000.rgb.jpg" in out and "train-000009.tar" in out and "002.depth.png" not in out


def test_inspect_names_shards_that_are_not_as_the_manifest_lists_them(tmp_path, capsys):
    import tarfile

    build_fake(tmp_path, n_seq=3, n_frames=8)  # 3 shards of two 4-frame clips
    folder = tmp_path / "shards" / "fake"
    short, changed, gone = sorted(folder.glob("train-*.tar"))
    members = tarfile.open(short).getmembers()
    second = next(m.name.split(".")[0] for m in members if m.name.split(".")[0] != members[0].name.split(".")[0])
    cut = min(m.offset for m in members if m.name.split(".")[0] == second)
    size = short.stat().st_size
    short.write_bytes(short.read_bytes()[:cut])  # a copy cut short: a valid tar holding only the first clip
    index_path(short).unlink()  # ... without its index, so it reads (shorter) without an error
    data = bytearray(changed.read_bytes())
    data[-100] ^= 0xFF  # same size, other bytes (in the end-of-archive zero blocks: no member changes)
    changed.write_bytes(bytes(data))
    gone.unlink()
    sheet = str(tmp_path / "sheet.png")
    assert data_prep_main(["inspect", str(folder), "--sheet", sheet]) == 0
    out = capsys.readouterr().out
    assert f"unreadable: {short}: {cut} bytes, its manifest.json record {size}" in out
    assert f"unreadable: {gone}: listed in manifest.json but missing" in out and str(changed) not in out
    assert data_prep_main(["inspect", str(folder), "--sheet", sheet, "--verify"]) == 0
    assert f"unreadable: {changed}: its SHA-256 differs from its manifest.json record" in capsys.readouterr().out
