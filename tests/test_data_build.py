"""``data_prep build``: clip grouping, cover-resize geometry, skipped frames, resume, CLI errors."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import webdataset as wds

from data_prep import cmd_build
from data_prep.__main__ import main as data_prep_main
from data_prep.build import BuildOptions, WorkerDied, build
from data_prep.readers.base import CorruptFrame
from data_prep.shards.codec import decode_depth, decode_depth_png
from gcrafter.geometry import cover_crop_params
from tests.data_fixtures import (
    FakeReader,
    assert_mask_aware_resample,
    build_fake,
    fake_depth,
    fake_K,
    make_root,
)


def _samples(folder, split="train"):
    urls = sorted(str(p) for p in folder.glob(f"{split}-*.tar"))
    return list(wds.DataPipeline(wds.SimpleShardList(urls), wds.tarfile_to_samples()))


def _shas(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.tar"))}


def test_clip_grouping_keys_and_manifest(tmp_path):
    res = build_fake(tmp_path, n_seq=2, n_frames=10)
    folder = tmp_path / "shards" / "fake"
    samples = _samples(folder)
    keys = [s["__key__"] for s in samples]
    assert keys == [f"seq_{i}/{st:06d}" for i in range(2) for st in (0, 4, 8)]  # dots made safe, no overlap
    lengths = [len(json.loads(s["meta.json"])["frame_ids"]) for s in samples]
    assert lengths == [4, 4, 2, 4, 4, 2]
    assert json.loads(samples[1]["meta.json"])["frame_ids"] == [4, 5, 6, 7]
    m = res.manifest
    assert m["dataset"] == "fake" and m["schema"] == 1 and m["video"] is True
    assert m["totals"]["frames"] == 20 and m["totals"]["samples"] == 6
    assert sum(s["frames"] for s in m["shards"]) == 20 and [s["name"] for s in m["shards"]] == [
        "train-000000.tar", "train-000001.tar", "train-000002.tar"]
    assert m["build"]["clip_len"] == 4 and m["build"]["height"] == 16 and m["skipped"]["total"] == 0
    for s in m["shards"]:
        assert (folder / s["name"]).stat().st_size == s["bytes"]


def test_image_dataset_one_frame_per_sample(tmp_path):
    build_fake(tmp_path, n_seq=1, n_frames=5, video=False)
    samples = _samples(tmp_path / "shards" / "fake")
    assert [s["__key__"] for s in samples] == [f"seq_0/{i:06d}" for i in range(5)]
    assert all(json.loads(s["meta.json"])["video"] is False for s in samples)


def test_cover_resize_intrinsics_and_mask_aware_depth(tmp_path):
    H, W, oh, ow = 30, 50, 16, 32
    build_fake(tmp_path, n_seq=1, n_frames=2, height=H, width=W)
    s = _samples(tmp_path / "shards" / "fake")[0]
    meta = json.loads(s["meta.json"])
    crop = cover_crop_params(H, W, oh, ow)
    K = crop.apply_to_intrinsics(torch.tensor(fake_K(H, W)))
    np.testing.assert_allclose(meta["K"][1], K.numpy(), rtol=1e-12)
    # every stored pixel holds the mask-aware resample of the input depth (valid where its nearest input is)
    z = decode_depth(decode_depth_png(s["001.depth.png"]), *meta["depth_range"])
    src = fake_depth(0, 1, H, W)
    reader = FakeReader(make_root(tmp_path), n_seq=1, n_frames=2, height=H, width=W)
    mask_src = reader.load_frame(reader.sequences()[0], 1).mask
    assert_mask_aware_resample(z, src, mask_src, crop, rtol=2e-4)
    # the ray through each stored pixel is the ray through its mapped input position (exact K)
    u = np.arange(ow)
    x_in = (u + crop.x0 + 0.5) / crop.scale_x - 0.5
    fx, _, cx, _ = fake_K(H, W)
    np.testing.assert_allclose((u - K[2].item()) / K[0].item(), (x_in - cx) / fx, atol=1e-12)


def test_corrupt_frames_split_clips_and_are_counted(tmp_path, caplog):
    corrupt = {(0, 5): CorruptFrame("bad png"), (1, 2): OSError("truncated file")}
    with caplog.at_level(logging.WARNING):
        res = build_fake(tmp_path, n_seq=2, n_frames=10, corrupt=corrupt, empty={(1, 9)})
    keys = [s["__key__"] for s in _samples(tmp_path / "shards" / "fake")]
    # seq 0: clip [4,8) split at 5 -> [4] and [6,7]; seq 1: [0,4) split at 2, [8,10) loses 9
    assert keys == ["seq_0/000000", "seq_0/000004", "seq_0/000006", "seq_0/000008",
                    "seq_1/000000", "seq_1/000003", "seq_1/000004", "seq_1/000008"]
    m = res.manifest
    assert m["skipped"] == {"total": 3, "reasons": {"CorruptFrame": 1, "OSError": 1, "empty_mask": 1}}
    assert m["totals"]["frames"] == 17
    assert any("bad png" in e for e in m["splits"]["train"]["skipped_examples"]["CorruptFrame"])
    assert "skipped frame" in caplog.text


def test_resume_after_interrupted_build_is_identical(tmp_path):
    ref = tmp_path / "ref"
    build_fake(tmp_path, out=ref, n_seq=3, n_frames=10)
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        build_fake(tmp_path, out=out, n_seq=3, n_frames=10, interrupt_at=(1, 6))
    partial = sorted(p.name for p in (out / "fake").glob("*.tar"))
    assert partial and len(partial) < 4 and not (out / "fake" / "manifest.json").exists()
    assert not list((out / "fake").glob(".*tmp*"))  # no half-written shard left
    res = build_fake(tmp_path, out=out, n_seq=3, n_frames=10)
    assert res.reused == len(partial) and res.built == 4 - len(partial)
    assert _shas(out / "fake") == _shas(ref / "fake")
    # a damaged complete shard is detected (hash) and rebuilt; the rest is reused
    victim = out / "fake" / "train-000001.tar"
    data = bytearray(victim.read_bytes())
    data[700] ^= 0xFF
    victim.write_bytes(bytes(data))
    res = build_fake(tmp_path, out=out, n_seq=3, n_frames=10)
    assert (res.built, res.reused) == (1, 3)
    assert _shas(out / "fake") == _shas(ref / "fake")
    ref_m = json.loads((ref / "fake" / "manifest.json").read_text())
    out_m = json.loads((out / "fake" / "manifest.json").read_text())
    assert ref_m["shards"] == out_m["shards"]


def test_rebuild_with_other_arguments_replaces_stale_shards(tmp_path):
    build_fake(tmp_path, n_seq=2, n_frames=10)
    folder = tmp_path / "shards" / "fake"
    assert len(list(folder.glob("train-*.tar"))) == 3
    res = build_fake(tmp_path, n_seq=2, n_frames=10,
                     opts=BuildOptions(clip_len=10, height=16, width=32, shard_frames=20, progress=False))
    assert res.built == 1 and [p.name for p in folder.glob("train-*.tar")] == ["train-000000.tar"]
    assert sorted(p.name for p in folder.glob("*.index.json")) == ["train-000000.tar.index.json"]  # stale ones gone


def test_shards_get_identical_member_indexes_and_a_rerun_indexes_older_shards(tmp_path):
    build_fake(tmp_path, out=tmp_path / "a", n_seq=2, n_frames=10)
    build_fake(tmp_path, out=tmp_path / "b", n_seq=2, n_frames=10)
    a, b = tmp_path / "a" / "fake", tmp_path / "b" / "fake"
    idx = {p.name: p.read_bytes() for p in sorted(a.glob("*.tar.index.json"))}
    assert len(idx) == 3 and idx == {p.name: p.read_bytes() for p in sorted(b.glob("*.tar.index.json"))}
    assert not list(a.glob(".*tmp*"))
    (a / "train-000001.tar.index.json").unlink()  # a shard built before member indexes
    stamp = (a / "train-000001.tar").stat().st_mtime_ns
    res = build_fake(tmp_path, out=tmp_path / "a", n_seq=2, n_frames=10)
    assert (res.built, res.reused) == (0, 3) and (a / "train-000001.tar").stat().st_mtime_ns == stamp
    assert (a / "train-000001.tar.index.json").read_bytes() == idx["train-000001.tar.index.json"]


@pytest.mark.slow
def test_parallel_build_matches_serial(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    build_fake(tmp_path, out=a, n_seq=3, n_frames=10)
    build_fake(tmp_path, out=b, n_seq=3, n_frames=10,
               opts=BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, workers=2, progress=False))
    assert _shas(a / "fake") == _shas(b / "fake")


def test_cli_wrong_root_is_one_line_error(tmp_path, capsys):
    rc = data_prep_main(["build", "vkitti2", "--root", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("error:")
    assert "nowhere" in err and "layout" in err


def test_cli_dispatcher_lists_commands_and_rejects_unknown(capsys):
    with pytest.raises(SystemExit) as exc:
        data_prep_main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in ("build", "synthetic", "inspect"):
        assert name in out
    assert data_prep_main(["no_such_command"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_build_rejects_bad_options(tmp_path):
    reader = FakeReader(make_root(tmp_path))
    with pytest.raises(ValueError, match="--clip-len"):
        build(reader, tmp_path / "o", BuildOptions(clip_len=0, progress=False))
    with pytest.raises(ValueError, match="--split"):
        build(reader, tmp_path / "o", BuildOptions(split="a.b", progress=False))


class _BadCameraReader(FakeReader):
    """Frames (0, 1) and (1, 2) come with a NaN focal length and a zero one (a broken camera file)."""

    def load_frame(self, seq, frame_id):
        frame = super().load_frame(seq, frame_id)
        bad = {(0, 1): [np.nan, 20.0, 10.0, 8.0], (1, 2): [0.0, 0.0, 10.0, 8.0]}.get((seq.extra["i"], int(frame_id)))
        if bad is not None:
            frame.K = np.array(bad)
        return frame


def test_frames_with_impossible_intrinsics_are_skipped_and_counted(tmp_path):
    reader = _BadCameraReader(make_root(tmp_path), n_seq=2, n_frames=4)
    res = build(reader, tmp_path / "o", BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, progress=False))
    assert res.skipped == {"CorruptFrame": 2}
    examples = res.manifest["splits"]["train"]["skipped_examples"]["CorruptFrame"]
    assert any("fake/seq.0@1" in e and "intrinsics" in e for e in examples)

    def strict(name):  # meta.json is strict JSON: NaN / Infinity are not numbers there
        raise ValueError(f"non-standard JSON constant {name}")

    samples = _samples(tmp_path / "o" / "fake")
    assert [s["__key__"] for s in samples] == ["seq_0/000000", "seq_0/000002", "seq_1/000000", "seq_1/000003"]
    for s in samples:
        for fx, fy, cx, cy in json.loads(s["meta.json"], parse_constant=strict)["K"]:
            assert np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0


def _killed_build(out, workers: int) -> subprocess.CompletedProcess:
    """A build of 4 one-shard sequences whose worker building shard 1 is SIGKILLed (out of memory), in a child
    process: a hang would otherwise hang the test run."""
    code = ("import sys; from pathlib import Path; from data_prep.build import BuildOptions; "
            "from tests.data_fixtures import build_fake; "
            f"build_fake(Path({str(out)!r}), out=Path({str(out / 'shards')!r}), n_seq=4, n_frames=8, kill_at=(1, 2), "
            f"opts=BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, workers={workers}, progress=False))")
    return subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                          text=True, timeout=120)


def test_a_killed_worker_ends_the_build_and_a_rerun_resumes(tmp_path):
    proc = _killed_build(tmp_path, workers=2)  # multiprocessing.Pool waited for the dead worker's shard forever
    assert proc.returncode != 0 and "WorkerDied" in proc.stderr and "rerun the same command" in proc.stderr
    folder = tmp_path / "shards" / "fake"
    assert "train-000001.tar" not in {p.name for p in folder.glob("*.tar")}  # the killed worker's shard
    res = build_fake(tmp_path, n_seq=4, n_frames=8)  # the rerun: finished shards reused, the others built
    assert res.built + res.reused == 4 and res.built >= 1 and not list(folder.glob(".*tmp*"))
    build_fake(tmp_path, out=tmp_path / "ref", n_seq=4, n_frames=8)
    assert _shas(folder) == _shas(tmp_path / "ref" / "fake")


def test_cli_reports_a_killed_worker_in_one_line(tmp_path, monkeypatch, capsys):
    def killed(*args, **kwargs):
        raise WorkerDied("a build worker process died (killed, e.g. out of memory); rerun the same command")

    monkeypatch.setattr(cmd_build, "build", killed)
    rc = data_prep_main(["build", "tartanair", "--root", str(tmp_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and err.startswith("error: tartanair: a build worker")
