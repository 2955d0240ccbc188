"""Locating and checking the released folder layouts (no model loading)."""

from __future__ import annotations

import pytest

from gcrafter.pipeline.components import find_svd_dir, load_components


def _svd(root):
    for part in ("vae", "image_encoder", "feature_extractor", "scheduler"):
        (root / part).mkdir(parents=True)
    return root


def test_find_svd_dir_order(tmp_path, monkeypatch):
    model = tmp_path / "model"
    model.mkdir()
    monkeypatch.delenv("GCRAFTER_SVD_DIR", raising=False)
    with pytest.raises(FileNotFoundError, match="--svd-dir"):
        find_svd_dir(model, None)
    env = _svd(tmp_path / "env_svd")
    monkeypatch.setenv("GCRAFTER_SVD_DIR", str(env))
    assert find_svd_dir(model, None) == env
    inside = _svd(model / "svd")
    assert find_svd_dir(model, None) == inside
    explicit = _svd(tmp_path / "explicit")
    assert find_svd_dir(model, explicit) == explicit
    (explicit / "scheduler").rmdir()
    with pytest.raises(FileNotFoundError, match="scheduler"):
        find_svd_dir(model, explicit)


def test_load_components_names_missing_folders(tmp_path):
    (tmp_path / "point_map_vae").mkdir()
    (tmp_path / "point_map_vae" / "config.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="unet_diff"):
        load_components(tmp_path, variant="diff")
    with pytest.raises(ValueError, match="variant"):
        load_components(tmp_path, variant="fast")
