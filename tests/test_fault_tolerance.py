"""Preemption checkpoint (a real SIGTERM through Lightning's handler) and RNG state restore, with
Lightning's own demo model (fast, in-process)."""

from __future__ import annotations

import random

import lightning as L
import numpy as np
import pytest
import torch
from lightning.pytorch.demos.boring_classes import BoringModel
from lightning.pytorch.utilities.exceptions import SIGTERMException

from gcrafter.tasks.fault_tolerance import PreemptionCheckpoint, RNGStateCheckpoint
from tests.run_fixtures import SigtermAt


def _trainer(tmp_path, max_steps, callbacks):
    return L.Trainer(default_root_dir=tmp_path, max_steps=max_steps, accelerator="cpu", logger=False,
                     enable_progress_bar=False, enable_model_summary=False,
                     callbacks=callbacks)


def test_sigterm_writes_last_ckpt_and_resume_continues(tmp_path):
    ckpt_dir = tmp_path / "checkpoints"
    trainer = _trainer(tmp_path, 12, [PreemptionCheckpoint(str(ckpt_dir)), SigtermAt(5), RNGStateCheckpoint()])
    with pytest.raises(SIGTERMException):
        trainer.fit(BoringModel())
    ckpt = torch.load(ckpt_dir / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 5
    assert ckpt["optimizer_states"] and "RNGStateCheckpoint" in str(ckpt["callbacks"].keys())

    resumed = _trainer(tmp_path, 12, [RNGStateCheckpoint()])
    resumed.fit(BoringModel(), ckpt_path=str(ckpt_dir / "last.ckpt"))
    assert resumed.global_step == 12


def test_rng_state_round_trip():
    cb = RNGStateCheckpoint()
    state = cb.state_dict()
    expected = (random.random(), torch.rand(3), np.random.rand(2))
    random.random(), torch.rand(3), np.random.rand(2)  # advance the generators
    cb.load_state_dict(state)
    assert random.random() == expected[0]
    torch.testing.assert_close(torch.rand(3), expected[1])
    np.testing.assert_array_equal(np.random.rand(2), expected[2])


def test_model_checkpoint_still_writes_last_ckpt_beside_the_preemption_callback(tmp_path):
    from lightning.pytorch.callbacks import ModelCheckpoint

    ckpt_dir = tmp_path / "checkpoints"
    keep = ModelCheckpoint(dirpath=ckpt_dir, filename="step{step:07d}", auto_insert_metric_name=False,
                           save_last=True, every_n_train_steps=2)
    trainer = L.Trainer(default_root_dir=tmp_path, max_steps=4, accelerator="cpu", logger=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                        callbacks=[keep, PreemptionCheckpoint(str(ckpt_dir))])
    trainer.fit(BoringModel())
    assert (ckpt_dir / "last.ckpt").is_file()
