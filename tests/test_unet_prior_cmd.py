"""``python -m data_prep prior``: prior members in schema v1, resumable, atomic, corrupt clips counted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import webdataset as wds

from data_prep.__main__ import main as data_prep_main
from data_prep.shards.manifest import sha256_file
from gcrafter.data.codec import decode_depth, decode_depth_png, member
from gcrafter.data.decode import decode_window
from gcrafter.models.prior_post import postprocess_prior
from gcrafter.models.priors import from_stored


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("shards")
    rc = data_prep_main(["synthetic", "--out", str(root), "--sequences", "2", "--frames", "3", "--val-sequences", "1",
                         "--height", "16", "--width", "32", "--no-progress"])
    assert rc == 0
    return root / "synthetic"


def _samples(path: Path) -> list[dict]:
    return list(wds.WebDataset(str(path), shardshuffle=False, empty_check=False))


def test_prior_members_resume_and_decode(shards, tmp_path):
    rc = data_prep_main(["prior", str(shards), "--model", "synthetic", "--seed", "1", "--no-progress"])
    assert rc == 0
    manifest = json.loads((shards / "manifest.json").read_text())
    assert manifest["prior"]["model"] == "synthetic (simulated prior)" and manifest["prior"]["samples"] == 3
    for rec in manifest["shards"]:  # records follow the rewritten files
        assert rec["sha256"] == sha256_file(shards / rec["name"])
    sample = _samples(shards / "train-000000.tar")[0]
    meta = json.loads(sample["meta.json"])
    n = len(meta["frame_ids"])
    assert meta["prior"]["model"] == "synthetic (simulated prior)" and len(meta["prior"]["nf"]) == n
    lo, hi = meta["prior"]["depth_range"]
    for i in range(n):
        codes = decode_depth_png(sample[member(i, "prior.png")])
        assert codes.dtype == np.uint16 and codes.shape == (16, 32)
        prior_depth = decode_depth(codes, lo, hi)
        gt = decode_depth(decode_depth_png(sample[member(i, "depth.png")]), *meta["depth_range"])
        assert not ((prior_depth > 0) & (gt == 0)).any()  # simulated from GT: never valid where GT is invalid
    # the DataModule's decoder reads the stored prior into the batch contract; it encodes like any prior
    clip = decode_window(sample, list(range(n)), priors=True)
    pdepth, pmask = clip["prior_depth"].reshape(n, 16, 32), clip["prior_mask"].reshape(n, 16, 32)
    pnf = clip["prior_nf"].reshape(n, 2)
    maps = postprocess_prior(from_stored(pdepth.float(), pmask, pnf), pmask)
    assert torch.isfinite(maps.residual_input()).all()
    torch.testing.assert_close(maps.nf[:, :, 0, 0], torch.tensor(meta["prior"]["nf"]), rtol=1e-4, atol=1e-5)
    # a rerun skips the finished shards (resumable): files untouched
    mtimes = {p.name: p.stat().st_mtime_ns for p in shards.glob("*.tar")}
    assert data_prep_main(["prior", str(shards), "--model", "synthetic", "--seed", "1", "--no-progress"]) == 0
    assert mtimes == {p.name: p.stat().st_mtime_ns for p in shards.glob("*.tar")}


def test_corrupt_clip_is_counted_not_fatal(shards):
    path = shards / "train-000000.tar"
    samples = _samples(path)
    bad_key = samples[0]["__key__"]
    with wds.TarWriter(str(path)) as w:  # a broken depth PNG in the first clip
        for s in samples:
            s = {k: v for k, v in s.items() if k == "__key__" or not k.startswith("__")}
            if s["__key__"] == bad_key:
                s[member(0, "depth.png")] = b"not a png"
            w.write(s)
    rc = data_prep_main(["prior", str(shards), "--model", "synthetic", "--overwrite", "--no-progress"])
    assert rc == 0
    manifest = json.loads((shards / "manifest.json").read_text())
    assert manifest["prior"]["skipped"] == {"total": 1, "reasons": {"CorruptMember": 1}}
    out = {s["__key__"]: s for s in _samples(path)}
    assert "prior" not in json.loads(out[bad_key]["meta.json"]) and member(0, "prior.png") not in out[bad_key]
    assert all("prior" in json.loads(s["meta.json"]) for k, s in out.items() if k != bad_key)


def test_moge_without_install_fails_cleanly(shards, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "moge", None)
    rc = data_prep_main(["prior", str(shards), "--model", "moge", "--checkpoint", "x.pt", "--no-progress"])
    assert rc == 2
    assert "MoGe v1 installed locally" in capsys.readouterr().err
    assert data_prep_main(["prior", str(shards / "nothing"), "--model", "synthetic"]) == 2
