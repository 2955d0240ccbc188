"""``python -m data_prep prior`` over damaged shards: a shard it cannot read whole, or one cut short at a sample
boundary (a valid, shorter tar), is left as it is, named and counted, and the other shards still get priors."""

from __future__ import annotations

import json
import tarfile

import webdataset as wds

from data_prep.__main__ import main as data_prep_main


def test_damaged_shards_are_named_left_untouched_and_the_rest_gets_priors(tmp_path, capsys):
    rc = data_prep_main(["synthetic", "--out", str(tmp_path), "--sequences", "3", "--frames", "2", "--clip-len", "1",
                         "--shard-frames", "2", "--val-sequences", "0", "--height", "16", "--width", "32",
                         "--no-progress"])
    assert rc == 0
    folder = tmp_path / "synthetic"
    before = json.loads((folder / "manifest.json").read_text())["shards"]
    assert [r["samples"] for r in before] == [2, 2, 2]
    cut = folder / "train-000000.tar"  # cut inside a member's data: tar reading fails
    first_jpg = next(m for m in tarfile.open(cut).getmembers() if m.name.endswith(".jpg"))
    cut.write_bytes(cut.read_bytes()[: first_jpg.offset_data + first_jpg.size // 2])
    short = folder / "train-000001.tar"  # cut where its second sample starts: a valid tar of one sample
    second = next(m for m in tarfile.open(short).getmembers() if m.name.endswith("000001.meta.json"))
    members = tarfile.open(short).getmembers()
    start = min(m.offset for m in members if m.name.split(".")[0] == second.name.split(".")[0])
    short.write_bytes(short.read_bytes()[:start])
    damaged = {p.name: p.read_bytes() for p in (cut, short)}
    capsys.readouterr()

    rc = data_prep_main(["prior", str(folder), "--model", "synthetic", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "train-000000.tar: cannot be read" in err and "train-000001.tar: holds 1 samples" in err
    assert {p.name: p.read_bytes() for p in (cut, short)} == damaged  # never rewritten as if whole
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["prior"]["unreadable_shards"] == ["train-000000.tar", "train-000001.tar"]
    assert manifest["shards"][:2] == before[:2]  # their records still describe the shards as built
    good = list(wds.WebDataset(str(folder / "train-000002.tar"), shardshuffle=False, empty_check=False))
    assert len(good) == 2 and all("prior" in json.loads(s["meta.json"]) for s in good)
