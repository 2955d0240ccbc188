"""Raw datasets damaged the way real downloads are (cut files, empty files, a missing sidecar, a ``--root`` one
level too high) and reruns after repairs: each damage is counted and logged with its file, never written."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from data_prep.__main__ import main as data_prep_main
from data_prep.build import BuildOptions, build
from data_prep.readers import CorruptFrame, LayoutError, get_reader
from data_prep.readers.io import decode_rgb, read_rgb
from tests.data_fixtures import FakeReader, make_root
from tests.reader_fixtures_3dkenburns_to_midair import write_hypersim, write_kenburns3d, write_matrixcity
from tests.reader_fixtures_mvs_synth_to_vkitti2 import write_mvs_synth, write_tartanair, write_vkitti2

OPTS = BuildOptions(height=16, width=32, progress=False)


def _cut(path, drop: int = 60) -> None:
    """Drop the last ``drop`` bytes of ``path``; OpenCV still decodes what is left (grey rows)."""
    data = path.read_bytes()
    path.write_bytes(data[:-drop])
    assert cv2.imread(str(path)) is not None  # the damage a plain cv2.imread lets through


def _build_without(tmp_path, write_tree, dataset: str, rel: str):
    """Write ``dataset``'s raw fixture tree, delete its file ``rel`` and build it: ``(result, deleted path)``."""
    write_tree(tmp_path / "raw")
    victim = tmp_path / "raw" / rel
    victim.unlink()
    return build(get_reader(dataset)(tmp_path / "raw"), tmp_path / "shards", OPTS), victim


def _one_corrupt_frame(res, *texts: str) -> None:
    """The build skipped exactly one frame as ``CorruptFrame``, and its logged example names all ``texts``."""
    assert res.skipped == {"CorruptFrame": 1}
    example = res.manifest["splits"]["train"]["skipped_examples"]["CorruptFrame"][0]
    assert all(t in example for t in texts), example


def test_cut_jpeg_is_a_corrupt_frame(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    path = tmp_path / "frame.jpg"
    cv2.imwrite(str(path), rgb)
    _cut(path, 400)
    with pytest.raises(CorruptFrame, match="frame.jpg: corrupt image"):
        read_rgb(path)
    with pytest.raises(CorruptFrame, match="image_3: corrupt image"):
        decode_rgb(path.read_bytes(), "image_3")


def test_build_skips_a_cut_jpeg_and_names_it(tmp_path, caplog):
    write_vkitti2(tmp_path / "raw")
    victim = tmp_path / "raw" / "Scene01/clone/frames/rgb/Camera_0/rgb_00001.jpg"
    _cut(victim)
    with caplog.at_level(logging.WARNING):
        res = build(get_reader("vkitti2")(tmp_path / "raw"), tmp_path / "shards", OPTS)
    assert res.skipped == {"CorruptFrame": 1}
    assert res.manifest["totals"]["frames"] == 11  # 12 frames, the cut one left out
    assert str(victim) in caplog.text
    assert str(victim) in res.manifest["splits"]["train"]["skipped_examples"]["CorruptFrame"][0]


def test_empty_depth_npy_is_a_corrupt_frame_naming_it(tmp_path):
    write_tartanair(tmp_path / "raw")
    victim = tmp_path / "raw" / "abandonedfactory/Easy/P000/depth_left/000001_left_depth.npy"
    victim.write_bytes(b"")
    reader = get_reader("tartanair")(tmp_path / "raw")
    seq = next(s for s in reader.sequences() if s.name == "abandonedfactory/Easy/P000")
    with pytest.raises(CorruptFrame, match="000001_left_depth.npy"):
        reader.load_frame(seq, 1)


def test_tartanair_root_one_level_too_high_is_a_layout_error(tmp_path):
    write_tartanair(tmp_path / "raw" / "tartanair")
    with pytest.raises(LayoutError, match="Easy"):  # it read a subset named tartanair/<env>/... before
        get_reader("tartanair")(tmp_path / "raw").check_layout()
    names = [s.name for s in get_reader("tartanair")(tmp_path / "raw" / "tartanair").sequences()]
    assert "amusement/amusement/Easy/P002" in names  # the doubled <env>/<env>/ of unzipping still reads


def test_kenburns_images_without_meta_json_are_a_counted_skip(tmp_path):
    write_kenburns3d(tmp_path / "raw")
    meta = tmp_path / "raw" / "autumn-flying" / "00002-meta.json"
    meta.unlink()
    reader = get_reader("3dkenburns")(tmp_path / "raw")
    ids = [i for s in reader.sequences() for i in s.frame_ids]
    assert not any(str(i).startswith("00002-") for i in ids)
    assert (str(meta), "meta.json missing for its view images") in reader.skipped


def test_unknown_reader_option_names_the_expected_ones(tmp_path, capsys):
    write_tartanair(tmp_path / "raw")
    rc = data_prep_main(["build", "tartanair", "--root", str(tmp_path / "raw"), "--out", str(tmp_path / "o"),
                         "--option", "sky_treshold=500"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "--option sky_treshold" in err and "sky_threshold" in err and "Traceback" not in err


def test_rerun_retries_the_frames_skipped_last_time(tmp_path):
    opts = BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, progress=False)
    out = tmp_path / "shards"
    first = build(FakeReader(make_root(tmp_path), corrupt={(1, 2): OSError("read error")}), out, opts)
    assert first.skipped == {"OSError": 1}
    ref = build(FakeReader(make_root(tmp_path)), tmp_path / "ref", opts)
    kept = build(FakeReader(make_root(tmp_path)), out, opts)  # a plain rerun keeps what is complete
    assert (kept.built, kept.reused) == (0, 3) and kept.skipped == {"OSError": 1}
    again = build(FakeReader(make_root(tmp_path)), out, replace(opts, retry_skipped=True))  # readable now
    assert (again.built, again.reused) == (1, 2) and again.skipped == {}
    assert again.manifest["shards"] == ref.manifest["shards"]
    assert all(json.loads(p.read_text())["skipped"] == {} for p in (out / "fake" / ".build").glob("*.json"))


def test_hypersim_colour_frame_without_depth_is_counted(tmp_path):
    res, victim = _build_without(tmp_path, write_hypersim, "hypersim",
                                 "ai_001_001/images/scene_cam_00_geometry_hdf5/frame.0001.depth_meters.hdf5")
    _one_corrupt_frame(res, str(victim))


def test_a_frame_of_another_resolution_is_not_given_the_native_intrinsics(tmp_path):
    write_vkitti2(tmp_path / "raw")
    for kind, ext in (("rgb", "jpg"), ("depth", "png")):  # one frame re-encoded at twice the size
        path = tmp_path / "raw" / f"Scene01/clone/frames/{kind}/Camera_0/{kind}_00001.{ext}"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST))
    res = build(get_reader("vkitti2")(tmp_path / "raw"), tmp_path / "shards", OPTS)
    _one_corrupt_frame(res, "rgb_00001.jpg", "principal point")


def test_an_unlistable_folder_is_one_error_line_naming_it(tmp_path, capsys, monkeypatch):
    write_tartanair(tmp_path / "raw")
    locked = tmp_path / "raw" / "abandonedfactory/Hard/P001/image_left"
    iterdir = Path.iterdir

    def guarded(self):
        if self == locked:
            raise PermissionError(13, "Permission denied", str(self))
        return iterdir(self)

    monkeypatch.setattr(Path, "iterdir", guarded)  # root ignores chmod, so the refusal is simulated
    rc = data_prep_main(["build", "tartanair", "--root", str(tmp_path / "raw"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    assert f"error: tartanair: [Errno 13] Permission denied: '{locked}'" in err


def test_matrixcity_block_with_a_cut_transforms_json_is_skipped_not_fatal(tmp_path):
    write_matrixcity(tmp_path / "raw")
    tf = tmp_path / "raw" / "big_city/aerial/train/big_high_block_1/transforms.json"
    tf.write_text(tf.read_text()[:40])
    res = build(get_reader("matrixcity")(tmp_path / "raw"), tmp_path / "shards", OPTS)
    assert res.manifest["totals"]["samples"] == 1  # the other block is built
    assert [i["input"] for i in res.skipped_inputs] == [str(tf)]


def test_a_rerun_after_data_prep_prior_keeps_the_priors(tmp_path):
    write_tartanair(tmp_path / "raw")
    build_cmd = ["build", "tartanair", "--root", str(tmp_path / "raw"), "--out", str(tmp_path / "o"),
                 "--height", "16", "--width", "32", "--no-progress"]
    assert data_prep_main(build_cmd) == 0
    assert data_prep_main(["prior", str(tmp_path / "o" / "tartanair"), "--model", "synthetic", "--no-progress"]) == 0
    shard = tmp_path / "o" / "tartanair" / "train-000000.tar"
    with_prior = shard.read_bytes()
    res = build(get_reader("tartanair")(tmp_path / "raw"), tmp_path / "o",
                BuildOptions(height=16, width=32, progress=False))
    assert (res.built, res.reused) == (0, 1)  # kept as `prior` rewrote it (it used to be rebuilt without priors)
    assert shard.read_bytes() == with_prior and res.manifest["prior"]["samples"] == 3


def test_a_missing_image_beside_its_depth_is_counted_and_splits_the_clip(tmp_path):
    res, victim = _build_without(tmp_path, write_mvs_synth, "mvs_synth", "GTAV_720/0000/images/0001.png")
    _one_corrupt_frame(res, str(victim))
    assert res.manifest["totals"]["samples"] == 3  # 0000 split into [0] and [2]: frames 0 and 2 are not adjacent


def test_a_damaged_manifest_is_named_by_inspect_and_refused_before_a_build(tmp_path, capsys):
    write_tartanair(tmp_path / "raw")
    build_cmd = ["build", "tartanair", "--root", str(tmp_path / "raw"), "--out", str(tmp_path / "o"),
                 "--height", "16", "--width", "32", "--no-progress"]
    assert data_prep_main(build_cmd) == 0
    manifest = tmp_path / "o" / "tartanair" / "manifest.json"
    manifest.write_text("{cut")
    capsys.readouterr()
    assert data_prep_main(["inspect", str(tmp_path / "o"), "--sheet", str(tmp_path / "s.png")]) == 0
    out = capsys.readouterr().out
    assert f"unreadable: {manifest}: not valid JSON" in out and "3 samples" in out
    (tmp_path / "o" / "tartanair" / "train-000000.tar").unlink()
    assert data_prep_main(build_cmd) == 2  # refused at the start, not after rebuilding the shard
    assert f"{manifest}: not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "o" / "tartanair" / "train-000000.tar").exists()
