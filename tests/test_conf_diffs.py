"""conf/ keeps one home per value: experiments and derived model configs are diffs, the preset picks the sizes,
the VAE's DataModule follows its representation."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

CONF = Path(__file__).resolve().parents[1] / "conf"
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


def _compose(overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def _leaves(node, prefix: str = "") -> dict:
    """Flattened ``{dotted key: raw value}`` of a YAML mapping (lists are leaves; ``defaults`` left out)."""
    out = {}
    for key, value in (node or {}).items():
        if key == "defaults" and not prefix:
            continue
        if isinstance(value, dict):
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _yaml(path: Path) -> dict:
    return yaml.safe_load(path.read_text()) or {}


def _model_of(experiment: dict) -> str:
    (model,) = [d["override /model"] for d in experiment["defaults"] if isinstance(d, dict) and "override /model" in d]
    return model


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiments_set_no_value_the_base_already_has(experiment):
    """Each experiment leaf differs from what the base config (with the experiment's model) already holds."""
    raw = _yaml(CONF / "experiment" / f"{experiment}.yaml")
    base = OmegaConf.to_container(_compose([f"model={_model_of(raw)}"]), resolve=False)
    copies = []
    for key, value in _leaves(raw).items():
        node = base
        for part in key.split("."):
            node = node.get(part, KeyError) if isinstance(node, dict) else KeyError
        if node is not KeyError and node == value:
            copies.append(f"{key}={value!r}")
    assert not copies, f"conf/experiment/{experiment}.yaml repeats base values: {copies}"
    # nothing set for the model group here is also set in the model file (where it would be dead)
    model_leaves = _leaves(_yaml(CONF / "model" / f"{_model_of(raw)}.yaml"))
    dead = [k for k in _leaves(raw) if k.startswith("model.") and k[len("model."):] in model_leaves]
    assert not dead, f"conf/experiment/{experiment}.yaml overrides conf/model values: {dead}"


def test_no_value_is_repeated_by_every_experiment():
    """A value all four experiments set alike belongs in the base config (one home)."""
    leaves = [_leaves(_yaml(CONF / "experiment" / f"{e}.yaml")) for e in EXPERIMENTS]
    shared = [k for k, v in leaves[0].items() if all(k in other and other[k] == v for other in leaves[1:])]
    assert not shared, f"set identically by every experiment: {shared}"


@pytest.mark.parametrize("child", ["vae_stage2", "unet_stage2"])
def test_derived_model_configs_are_diffs(child):
    raw = _yaml(CONF / "model" / f"{child}.yaml")
    parents = [d for d in raw["defaults"] if d != "_self_"]
    parent = _leaves(_yaml(CONF / "model" / f"{parents[0]}.yaml"))
    copies = [k for k, v in _leaves(raw).items() if k in parent and parent[k] == v]
    assert not copies, f"conf/model/{child}.yaml repeats conf/model/{parents[0]}.yaml: {copies}"


@pytest.mark.parametrize("experiment", ["vae_stage1", "vae_stage2"])
def test_vae_datamodule_follows_the_model_representation(experiment):
    cfg = _compose([f"+experiment={experiment}", "preset=quickstart", "model.representation=cuboid"])
    assert cfg.data.representation == "cuboid"
    assert _compose([f"+experiment={experiment}"]).data.representation == "decoupled"


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_the_preset_not_the_data_group_picks_batch_and_clip_length(experiment):
    """Full-size models on the synthetic shards train the stage's batch; the quickstart on any data its own."""
    full = _compose([f"+experiment={experiment}", "data=synthetic"])
    assert full.data.batch_size == full.stage.batch_size
    assert list(full.data.num_frames) == list(full.stage.frames)
    quick = _compose([f"+experiment={experiment}", "preset=quickstart", "data=mix"])
    assert quick.data.batch_size == quick.stage.quickstart.batch_size
    assert list(quick.data.num_frames) == list(quick.stage.quickstart.frames)


def test_unet_learning_rate_has_one_home():
    """The UNet's lr comes from the experiment's stage.lr for the preset; conf/model holds no second literal."""
    lr = _leaves(_yaml(CONF / "model" / "unet_stage1.yaml"))["optimizer.lr"]
    assert isinstance(lr, str) and lr.startswith("${"), lr
    for stage in (1, 2):
        for preset in ("full", "quickstart"):
            cfg = _compose([f"+experiment=unet_stage{stage}", f"preset={preset}"])
            assert cfg.model.optimizer.lr == cfg.stage.lr[preset]
        assert _compose([f"+experiment=unet_stage{stage}"]).model.optimizer.lr == 1e-5  # the paper's
