"""Hydra: the VAE experiments, every Table 4 ablation row and the sweep compose and run (fast_dev_run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from gcrafter.cli.sweep_summary import main as sweep_summary
from tests.vae_fixtures import ABLATION_ROWS, build_tiny_shards, compose_vae, quick_overrides
from train import train

ROWS = {  # Table 4: representation, L_ms, temporal layers, latent alignment
    "r1_cuboid": ("cuboid", True, False, True),
    "r2_decoupled": ("decoupled", True, False, True),
    "r3_no_ms": ("decoupled", False, False, True),
    "r4_full": ("decoupled", True, True, True),
    "r5_no_alignment": ("decoupled", True, True, False),
}


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return build_tiny_shards(tmp_path_factory.mktemp("vae_shards"))


@pytest.mark.parametrize("preset", ["full", "quickstart"])
def test_stage_nodes_and_models(preset, tmp_path):
    s1 = compose_vae(["+experiment=vae_stage1", f"preset={preset}", f"paths.root_dir={tmp_path}"])
    s2 = compose_vae(["+experiment=vae_stage2", f"preset={preset}", f"paths.root_dir={tmp_path}"])
    assert (s1.stage.max_steps, s1.stage.batch_size, list(s1.stage.frames)) == (40000, 64, [1, 1])
    assert (s2.stage.max_steps, s2.stage.batch_size, list(s2.stage.frames)) == (20000, 8, [1, 8])
    assert s2.stage.previous == "vae_stage1" and s1.stage.previous is None
    assert s1.model._target_.endswith("VAEStage1Task") and s2.model._target_.endswith("VAEStage2Task")
    assert s1.model.optimizer._partial_ and s1.model.optimizer.lr == 1e-4
    want = "tiny" if preset == "quickstart" else "released"
    assert s1.pmap_vae.enc_block_out_channels == ([32, 64] if want == "tiny" else [128, 256, 512, 512])
    if preset == "quickstart":
        assert s1.data.batch_size == s1.stage.quickstart.batch_size
        assert list(s2.data.num_frames) == list(s2.stage.quickstart.frames)
    else:
        assert s1.data.batch_size == 64 and list(s2.data.num_frames) == [1, 8]


@pytest.mark.parametrize("row", ABLATION_ROWS)
def test_ablation_rows_compose(row, tmp_path):
    cfg = compose_vae(["+experiment=vae_stage1", "preset=quickstart", f"+vae_ablation={row}", f"paths.root_dir={tmp_path}"])
    m = cfg.model
    assert (m.representation, m.use_ms, m.temporal, m.latent_alignment) == ROWS[row]
    assert cfg.vae_ablation_name == row
    assert cfg.data.representation == m.representation
    assert cfg.pmap_vae.in_channels == (5 if m.representation == "cuboid" else 4)


def test_sweep_lists_the_five_rows(tmp_path):
    cfg = compose_vae(["+experiment=vae_stage1", "+sweep=vae_ablation", f"paths.root_dir={tmp_path}"])
    assert cfg.hydra.sweeper.params["+vae_ablation"].split(",") == list(ABLATION_ROWS)
    assert OmegaConf.to_container(cfg.hydra.sweep, resolve=False)["subdir"] == "${vae_ablation_name}"
    s2 = compose_vae(["+experiment=vae_stage2", "+sweep=vae_ablation_stage2", f"sweep_from={tmp_path}/ms",
                      "+vae_ablation=r4_full", f"paths.root_dir={tmp_path}"])
    assert s2.init_from == f"{tmp_path}/ms/r4_full"


@pytest.mark.parametrize("row", ABLATION_ROWS)
def test_ablation_rows_fast_dev_run(row, shards, tmp_path):
    cfg = compose_vae(["+experiment=vae_stage1", f"+vae_ablation={row}", *quick_overrides(tmp_path, shards)], False)
    metrics = train(cfg)
    assert "train/loss" in metrics and "val/rel_p" in metrics
    assert ("train/identity" in metrics) == ROWS[row][3]
    assert ("train/ms" in metrics) == ROWS[row][1]
    export = Path(tmp_path) / "run" / "export" / "point_map_vae"
    assert json.loads((export / "config.json").read_text())["in_channels"] == (5 if row == "r1_cuboid" else 4)


def test_stage2_fast_dev_run_from_stage1_run(shards, tmp_path):
    train(compose_vae(["+experiment=vae_stage1", *quick_overrides(tmp_path / "s1", shards)], False))
    cfg = compose_vae(["+experiment=vae_stage2", f"init_from={tmp_path}/s1/run",
                       *quick_overrides(tmp_path / "s2", shards, "stage.quickstart.frames=[2,3]")], False)
    metrics = train(cfg)
    assert "val/rel_p" in metrics and "train/identity" not in metrics
    assert (tmp_path / "s2" / "run" / "export" / "point_map_vae" / "config.json").is_file()


def test_sweep_summary_gathers_runs(tmp_path, capsys):
    for i, row in enumerate(("r1_cuboid", "r4_full")):
        run = tmp_path / row
        run.mkdir()
        (run / "run.json").write_text(json.dumps({
            "stage": "vae_stage1", "status": "finished", "global_step": 10,
            "metrics": {"val/rel_p": 0.05 + i, "val/delta_p": 0.9, "val/rel_d": 0.04, "val/delta_d": 0.95}}))
        (run / "config.yaml").write_text(OmegaConf.to_yaml({"vae_ablation_name": row, "model": {
            "representation": "cuboid" if i == 0 else "decoupled", "use_ms": True, "temporal": bool(i),
            "latent_alignment": True}}))
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "run.json").write_text("{not json")
    assert sweep_summary([str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "| r1_cuboid | vae_stage1 | cuboid | yes | no | yes | 5.00 | 90.0 | 4.00 | 95.0 | finished |" in out.out
    assert "broken" in out.err
    rows = (tmp_path / "summary.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("run,stage,row,representation")
    (tmp_path / "empty").mkdir()
    assert sweep_summary([str(tmp_path / "empty")]) == 1
