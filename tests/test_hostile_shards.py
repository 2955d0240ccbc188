"""Image members that decode only partly are corrupt: a JPEG cut short (which some decoder builds still turn
into an image) and a PNG whose chunk fails its CRC are counted in the skip counter (``train/data_skipped``) and skipped,
and training batches still come."""

from __future__ import annotations

import io
import logging
import tarfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from data_prep.build import BuildOptions
from gcrafter.data.codec import CorruptMember, decode_depth_png, decode_rgb_jpeg
from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.stream import SKIPPED
from gcrafter.data.tario import write_index
from tests.data_fixtures import build_fake


def _cut_jpeg(data: bytes) -> bytes:
    """The first 70% of a JPEG: no end marker (some libjpeg builds decode it anyway, the missing rows grey)."""
    return data[: int(len(data) * 0.7)]


def _bad_crc_png(data: bytes) -> bytes:
    """A PNG with one bit flipped in the stored CRC of its first data chunk."""
    pos = data.index(b"IDAT") - 4
    length = int.from_bytes(data[pos : pos + 4], "big")
    crc = pos + 8 + length
    return data[:crc] + bytes([data[crc] ^ 0x01]) + data[crc + 1 :]


def _damage(shard: Path, edits: dict) -> list[str]:
    """Rewrite ``shard`` with ``edits[suffix](bytes)`` applied to the first member of each suffix, and index it
    again: members damaged before the shard was written (its member CRC-32s agree with the bytes)."""
    with tarfile.open(shard) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar.getmembers() if m.isfile()]
    done, out = [], io.BytesIO()
    with tarfile.open(fileobj=out, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for m, data in members:
            for suffix, edit in edits.items():
                if m.name.endswith(suffix) and suffix not in [d.split(":")[0] for d in done]:
                    data = edit(data)
                    done.append(f"{suffix}:{m.name}")
            m.size = len(data)
            tar.addfile(m, io.BytesIO(data))
    shard.write_bytes(out.getvalue())
    write_index(shard)
    return done


def test_codec_refuses_incomplete_images():
    rgb = np.random.default_rng(0).integers(0, 255, (32, 48, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", rgb)[1].tobytes()
    png = cv2.imencode(".png", np.full((8, 8), 300, np.uint16))[1].tobytes()
    assert decode_rgb_jpeg(jpeg).shape == (32, 48, 3) and decode_depth_png(png).shape == (8, 8)
    with pytest.raises(CorruptMember, match="RGB JPEG .* not complete: .*EOI"):
        decode_rgb_jpeg(_cut_jpeg(jpeg))
    with pytest.raises(CorruptMember, match="depth PNG .* not complete: .*CRC"):
        decode_depth_png(_bad_crc_png(png))


@pytest.mark.parametrize("mode", ["image", "clip"])
def test_partly_decodable_members_are_counted_and_skipped(tmp_path, caplog, mode):
    opts = BuildOptions(clip_len=4, height=16, width=32, shard_frames=4, progress=False)
    build_fake(tmp_path, opts=opts, n_seq=3, n_frames=4)  # 3 shards of one 4-frame clip; the third stays intact
    shards = sorted((tmp_path / "shards" / "fake").glob("train-*.tar"))
    damaged = _damage(shards[0], {".rgb.jpg": lambda b: _cut_jpeg(b)})
    damaged += _damage(shards[1], {".depth.png": _bad_crc_png})
    assert len(damaged) == 2
    dm = ShardDataModule(str(tmp_path / "shards"), {"fake": 1.0}, mode=mode, batch_size=2, num_workers=0,
                         num_frames=(4, 4) if mode == "clip" else (1, 1), frames_per_clip=4, shuffle_buffer=2,
                         epoch_batches=10, pin_memory=False)
    SKIPPED.reset()
    with caplog.at_level(logging.WARNING, logger="gcrafter.data.stream"):
        it = iter(dm.train_stream())
        batches = [next(it) for _ in range(30)]
    assert all(b["rgb"].shape[0] == len(b["depth_codes"]["depth"]) == 2 for b in batches)  # full batches, intact frames
    assert SKIPPED.counts["CorruptMember"] >= 2
    assert batches[-1]["data_skipped"][1] == SKIPPED.total()
    log = caplog.text
    assert "RGB JPEG" in log and "truncated" in log
    assert "depth PNG" in log and "CRC" in log
