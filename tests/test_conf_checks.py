"""validate_config names the key before anything is built: an unset ``???``, an interpolation to a key that is
not in the config, a dataset without shards."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from gcrafter.config_checks import ConfigError, validate_config

CONF = Path(__file__).resolve().parents[1] / "conf"


def _compose(overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


@pytest.mark.parametrize(("overrides", "message"), [
    # a Table 5 row on its own, without the sweep that declares vae_no_alignment
    (["+experiment=unet_stage1", "+unet_ablation=r1_no_alignment"],
     r"model\.vae_from=\$\{vae_no_alignment\}: vae_no_alignment is not in the config; add it with \+vae_no_alignment="),
    # the Table 5 sweep without the VAE trained without L_identity
    (["+experiment=unet_stage1", "+sweep=unet_ablation", "+unet_ablation=r1_no_alignment"],
     r"vae_no_alignment is not set \(\?\?\? in the config\); pass vae_no_alignment=VALUE"),
    # a stage-2 sweep without the stage-1 multirun dir
    (["+experiment=vae_stage2", "+sweep=vae_ablation_stage2", "+vae_ablation=r4_full"],
     r"init_from=\$\{sweep_from\}/\$\{vae_ablation_name\}: sweep_from is not set .*pass sweep_from=VALUE"),
    (["+experiment=unet_stage1", "prior=custom"], r"prior\._target_ is not set .*pass .*prior\._target_=VALUE"),
])
def test_unset_and_dangling_values_name_the_key(overrides, message, tmp_path):
    cfg = _compose([*overrides, "preset=quickstart", f"paths.root_dir={tmp_path}"])
    with pytest.raises(ConfigError, match=message):
        validate_config(cfg)


def test_rows_that_do_not_use_a_sweep_key_run_without_it(tmp_path):
    """vae_no_alignment matters only to the row that reads it: the other Table 5 rows validate without it."""
    cfg = _compose(["+experiment=unet_stage1", "+sweep=unet_ablation", "+unet_ablation=r2_no_prior",
                    "preset=quickstart", f"paths.root_dir={tmp_path}"])
    validate_config(cfg)


def test_datasets_without_shards_are_named(tmp_path):
    from data_prep.synthetic import ensure_synthetic_shards

    ensure_synthetic_shards(tmp_path / "shards", sequences=1, frames=2, val_sequences=0, seed=0, height=32, width=64)
    (tmp_path / "shards" / "hypersim").mkdir()  # a folder without shards
    base = ["+experiment=vae_stage1", "preset=quickstart", "data.build_synthetic=null",
            f"paths.data_dir={tmp_path / 'shards'}", f"paths.root_dir={tmp_path}"]
    validate_config(_compose(base))  # the synthetic shards are there
    cfg = _compose([*base, "+data.datasets.hypersim=75", "+data.datasets.irs=103"])
    with pytest.raises(ConfigError, match=r"data\.datasets: 2 of 3 have no train-\*\.tar shards .*: hypersim, irs\. "
                                          r"shard directory .*hypersim holds no train-\*\.tar shards") as err:
        validate_config(cfg)
    assert "data_prep build hypersim" in str(err.value) and "synthetic" not in str(err.value).split(":")[2]
