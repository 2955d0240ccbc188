"""``data_prep inspect``: statistics of shard sets and the contact sheet."""

from __future__ import annotations

import cv2

from data_prep.__main__ import main as data_prep_main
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
