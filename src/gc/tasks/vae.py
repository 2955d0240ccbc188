"""Point-map VAE training, stage 1 (images, residual encoder + decoder from scratch) and stage 2 (videos,
the decoder's temporal layers only). The frozen SVD VAE encodes the normalised disparity; the point-map VAE
adds its residual offset to the posterior mean and decodes ``[point channels, mask logit]``.

Batches follow :mod:`gcrafter.data.targets`: the compact keys plus ``batch["targets"]`` (the
:func:`make_targets` dict the DataModule adds on the device). Networks are built here from plain config dicts, so checkpoints hold no pickled modules, and
:meth:`PointMapVAETask.export` writes ``point_map_vae/`` in the released ``save_pretrained`` layout.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path

import torch

from gcrafter.data.targets import make_targets, pmap_channels
from gcrafter.losses import VAEObjective
from gcrafter.metrics import PointMapMetrics
from gcrafter.models import PointMapVAE, representation_channels
from gcrafter.models.checkpointing import checkpoint_temporal_decoder
from gcrafter.models.pmap_recovery import heads_to_points
from gcrafter.tasks.visualize import first_clip_visuals

from .frozen_parts import build_svd_vae, export_frozen
from .step_rng import training_generator
from .task_base import TrainTask, describe_factory, plain

__all__ = ["PMAP_VAE_DIR", "PointMapVAETask", "VAEStage1Task", "VAEStage2Task"]

log = logging.getLogger(__name__)
PMAP_VAE_DIR = "point_map_vae"


class PointMapVAETask(TrainTask):
    """Shared forward, objective, validation metrics and export of both VAE stages.

    :param svd: ``svd`` config node (``dir`` or ``tiny_vae``).
    :param pmap_vae: :class:`PointMapVAE` config kwargs; ``in_channels``/``out_channels`` follow
        ``representation`` (:func:`representation_channels`) where left out, and must match it where given.
    :param representation: ``decoupled`` (released) or ``cuboid`` (ablation).
    :param use_ms: multi-scale depth loss on/off (ablation).
    :param temporal: decoder temporal layers on/off (ablation; off = purely per-frame decoder).
    :param latent_alignment: L_identity on/off (ablation).
    :param latent: ``mode`` (the posterior mean, as inference encodes) or ``sample`` of the point-map posterior.
    :param gradient_checkpointing: activation checkpointing in both VAEs.
    :param init_from: an export directory with ``point_map_vae/`` (given by train.py).
    """

    uses_identity = True  # stage 2 overrides: its encoder is frozen, so L_identity is constant

    def __init__(
        self,
        svd: Mapping,
        pmap_vae: Mapping,
        optimizer: Callable,
        scheduler: Callable | None = None,
        representation: str = "decoupled",
        use_ms: bool = True,
        temporal: bool = True,
        latent_alignment: bool = True,
        lambda_n: float = 1.0,
        lambda_mask: float = 1.0,
        ms_alphas: tuple[int, ...] = (2, 4, 8, 16),
        latent: str = "mode",
        gradient_checkpointing: bool = False,
        max_skipped_batches: int = 100,
        init_from: str | None = None,
    ):
        super().__init__(optimizer, scheduler, max_skipped_batches)
        if latent not in ("mode", "sample"):
            raise ValueError(f"model.latent must be 'mode' or 'sample', got {latent!r}")
        self.save_hyperparameters(
            {
                "svd": plain(svd),
                "pmap_vae": plain(pmap_vae),
                "representation": representation,
                "use_ms": use_ms,
                "temporal": temporal,
                "latent_alignment": latent_alignment,
                "lambda_n": lambda_n,
                "lambda_mask": lambda_mask,
                "ms_alphas": plain(ms_alphas),
                "latent": latent,
                "gradient_checkpointing": gradient_checkpointing,
                "max_skipped_batches": max_skipped_batches,
                "init_from": init_from,
                "optimizer": describe_factory(optimizer),
                "scheduler": describe_factory(scheduler),
            }
        )
        self.representation = representation
        self.temporal = bool(temporal)
        self.latent = latent
        self.svd_vae = build_svd_vae(svd, init_from)  # stage 2: the one exported with stage 1
        self.pmap_vae = self.build_pmap_vae(plain(pmap_vae), init_from)
        self.use_identity = bool(latent_alignment) and self.uses_identity
        self.objective = VAEObjective(lambda_n, lambda_mask, use_ms, self.use_identity, tuple(ms_alphas), representation)
        if gradient_checkpointing:
            self.pmap_vae.enable_gradient_checkpointing()  # per layer in the decoder's trunk (PointMapVAE)
            self.svd_vae.enable_gradient_checkpointing()  # L_identity backpropagates through its decoder:
            checkpoint_temporal_decoder(self.svd_vae.decoder, True)  # per layer too
        self.freeze_for_stage()
        self.val_metrics = PointMapMetrics()
        self.latest_visuals: dict[str, torch.Tensor] = {}
        self.first_val_rel_p: tuple[int, float] | None = None  # (step, val/rel_p) of the first validation pass

    # -- networks ---------------------------------------------------------------------------------------

    def check_representation(self, config: Mapping, where: str) -> None:
        """Raise if a PointMapVAE config does not fit ``self.representation``."""
        want = representation_channels(self.representation)
        got_in, got_out = int(config["in_channels"]), tuple(int(c) for c in config["out_channels"])
        if got_in != want["in_channels"] or got_out != want["out_channels"]:
            raise ValueError(
                f"{where}: in_channels={got_in}, out_channels={list(got_out)} do not fit "
                f"model.representation={self.representation!r} (needs in_channels={want['in_channels']}, "
                f"out_channels={list(want['out_channels'])})"
            )

    def build_pmap_vae(self, config: dict, init_from: str | None) -> PointMapVAE:
        """Stage 1: fresh (or continued from ``init_from``); stage 2 overrides (requires ``init_from``)."""
        if init_from is not None:
            vae = self.load_pmap_vae(init_from)
        else:
            config = {**representation_channels(self.representation), **config}  # [N, C, H, W] in, one head each
            self.check_representation(config, "pmap_vae")
            vae = PointMapVAE(**config)
            vae.zero_temporal_side_taps()  # untrainable on single frames; stage 2 starts near the per-frame decoder
        if not self.temporal:
            vae.disable_temporal_layers()
        return vae

    def load_pmap_vae(self, init_from: str) -> PointMapVAE:
        path = Path(init_from) / PMAP_VAE_DIR
        if not (path / "config.json").is_file():
            raise FileNotFoundError(f"init_from={init_from}: expected {path}/config.json (an export dir of a VAE run)")
        vae = PointMapVAE.from_pretrained(path).train()  # from_pretrained returns eval mode
        self.check_representation(vae.config, str(path / "config.json"))
        log.info("Loaded point-map VAE from %s", path)
        return vae

    def freeze_for_stage(self) -> None:
        """Stage 1 trains the whole point-map VAE (temporal layers frozen when ``temporal`` is off)."""
        self.pmap_vae.requires_grad_(True)
        if not self.temporal:
            for _, param in self.pmap_vae.temporal_parameters():
                param.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        self.svd_vae.eval()  # frozen in every stage
        return self

    # -- forward ----------------------------------------------------------------------------------------

    def targets(self, batch: dict) -> dict:
        """The batch's :func:`make_targets` dict (``batch["targets"]``, as the DataModule adds it, or keys merged
        into the batch); recomputed from the compact keys when missing or made for another representation."""
        channels = pmap_channels(self.representation)
        for candidate in (batch.get("targets"), batch):
            if isinstance(candidate, dict) and "pmap" in candidate and candidate["pmap"].shape[2] == channels:
                return candidate
        if "depth" not in batch and "depth_codes" not in batch:
            raise KeyError("VAE batch: needs make_targets keys (pmap, points, mask, disp, vae_input), depth/mask/K "
                           "or the loader's depth_codes")
        return make_targets(batch, representation=self.representation)

    def forward(self, targets: dict, identity: bool = True,
                generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Encode and decode one batch. Returns ``heads [B,T,C+1,H,W]``, ``pred_pmap [B,T,C,H,W]``,
        ``pred_mask [B,T,H,W]`` (logit), ``z [B*T, c, h, w]`` (unscaled latent) and, with L_identity (and
        ``identity``), ``svd_decoded [B,T,3,H,W]``. ``generator``: the posterior draw of ``latent=sample``."""
        disp = targets["disp"]  # [B, T, H, W]
        B, T = disp.shape[:2]
        disp3 = disp.flatten(0, 1)[:, None].expand(-1, 3, -1, -1).contiguous()  # [B*T, 3, H, W]
        with torch.no_grad():
            posterior = self.svd_vae.encode(disp3).latent_dist
        x = targets["vae_input"].flatten(0, 1)  # [B*T, C+2, H, W]
        encoder_trains = any(p.requires_grad for p in self.pmap_vae.encoder.parameters())
        with torch.set_grad_enabled(torch.is_grad_enabled() and encoder_trains):  # stage 2: no encoder graph
            dist = self.pmap_vae.encode(x, posterior)
            z = dist.sample(generator) if self.latent == "sample" and self.training else dist.mode()  # [B*T, c, h, w]
        heads = torch.cat(self.pmap_vae.decode(z, num_frames=T), dim=1).unflatten(0, (B, T))  # [B, T, C+1, H, W]
        out = {"heads": heads, "pred_pmap": heads[:, :, :-1], "pred_mask": heads[:, :, -1], "z": z}
        if self.use_identity and identity:
            out["svd_decoded"] = self.svd_vae.decode(z, num_frames=T).sample.unflatten(0, (B, T))  # [B, T, 3, H, W]
        return out

    @torch.no_grad()
    def predict_points(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The VAE's reconstruction of a compact batch (what validation scores): ``points [B, T, H, W, 3]`` in the
        batch's depth scale and the predicted ``mask [B, T, H, W]`` (bool). Call it in eval mode."""
        out = self(self.targets(batch), identity=False)
        return heads_to_points(out["heads"], self.representation)  # [B, T, H, W, 3], [B, T, H, W]

    def step(self, batch: dict, prefix: str,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict, dict]:
        targets = self.targets(batch)
        out = self(targets, generator=generator)
        loss, metrics = self.objective(out["pred_pmap"], out["pred_mask"], targets, out.get("svd_decoded"), prefix)
        return loss, metrics, {**out, "targets": targets}

    # -- Lightning hooks --------------------------------------------------------------------------------

    def training_step(self, batch: dict, batch_idx: int):
        # latent=sample: the posterior draw from the (seed, rank, step) generator, so ranks differ
        gen = training_generator(self, batch_idx, batch["mask"].device) if self.latent == "sample" else None
        loss, metrics, _ = self.step(batch, "train", gen)
        batch_size = int(batch["mask"].shape[0])
        self.log_dict({k: v for k, v in metrics.items() if k != "train/loss"}, on_step=True, batch_size=batch_size)
        self.log("train/loss", metrics["train/loss"], on_step=True, prog_bar=True, batch_size=batch_size)
        return self.guard_loss(loss)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        loss, metrics, out = self.step(batch, "val")
        targets = out["targets"]
        if not self.log_val_terms(metrics, batch, int(targets["mask"].shape[0])):
            return  # a stand-in that keeps the ranks' batch counts equal
        points, pred_mask = heads_to_points(out["heads"], self.representation)  # [B, T, H, W, 3], [B, T, H, W]
        self.val_metrics.update(points.float(), targets["points"].float(), targets["mask"])
        if batch_idx == 0:
            self.latest_visuals = first_clip_visuals(targets, points, pred_mask)

    def on_validation_epoch_end(self) -> None:
        # compute() already synchronised the metric over ranks; sync_dist averages identical values
        results = self.log_video_metrics(self.val_metrics, sync_dist=True)
        rel_p = float(results["rel_p"])
        if self.first_val_rel_p is None:  # the sanity pass before training (num_sanity_val_steps=-1) or the first
            self.first_val_rel_p = (int(self.global_step), rel_p)
        if not self.trainer.sanity_checking:  # Lightning drops what is logged during the sanity pass
            self.log("val/rel_p_first", self.first_val_rel_p[1], sync_dist=True)  # vs the last val/rel_p (run.json)

    def on_train_end(self) -> None:
        if self.first_val_rel_p is not None:
            last = self.trainer.callback_metrics.get("val/rel_p")
            log.info("val/rel_p: %.4f at step %d (first validation) -> %s at step %d (last)", self.first_val_rel_p[1],
                     self.first_val_rel_p[0], f"{float(last):.4f}" if last is not None else "n/a", self.global_step)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Checkpoints leave out the frozen SVD VAE (rebuilt from ``svd`` config on load)."""
        super().on_save_checkpoint(checkpoint)
        checkpoint["first_val_rel_p"] = self.first_val_rel_p
        state = checkpoint.get("state_dict", {})
        for key in [k for k in state if k.startswith("svd_vae.")]:
            del state[key]

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        super().on_load_checkpoint(checkpoint)
        state = checkpoint.setdefault("state_dict", {})
        for key, value in self.svd_vae.state_dict(prefix="svd_vae.").items():
            state.setdefault(key, value)  # strict loading stays on for everything that is trained
        first = checkpoint.get("first_val_rel_p")
        self.first_val_rel_p = tuple(first) if first is not None else None

    # -- export -----------------------------------------------------------------------------------------

    def export(self, out_dir: str | Path) -> Path:
        """Write ``out_dir/point_map_vae/`` (config.json + safetensors, released layout) and, with a tiny SVD VAE,
        ``out_dir/svd/vae/`` (the frozen VAE it was trained against, for the next stage); returns the first."""
        path = Path(out_dir) / PMAP_VAE_DIR
        self.pmap_vae.save_pretrained(path)
        if self.hparams["svd"].get("dir") is None:
            export_frozen(out_dir, self.svd_vae)
        return path

    def trainable_parameters(self) -> list[torch.nn.Parameter]:
        return [p for p in self.pmap_vae.parameters() if p.requires_grad]


class VAEStage1Task(PointMapVAETask):
    """Stage 1: residual encoder + decoder from scratch on RGB-D images (``T = 1``), all VAE losses."""


class VAEStage2Task(PointMapVAETask):
    """Stage 2: the decoder's temporal layers only, on clips; loads stage 1 from ``init_from``.

    The residual encoder is frozen, so z_pmap and hence L_identity do not depend on any trained parameter:
    the term is skipped.
    """

    uses_identity = False

    def build_pmap_vae(self, config: dict, init_from: str | None) -> PointMapVAE:
        if init_from is None:
            raise ValueError(
                "VAE stage 2 needs init_from: a vae_stage1 run directory or an export directory with point_map_vae/ "
                "(init_from=auto finds the newest finished vae_stage1 run of the same preset)"
            )
        if not self.temporal:
            raise ValueError("model.temporal=false: stage 2 trains only the decoder's temporal layers, so there is nothing to train")
        vae = self.load_pmap_vae(init_from)
        if not vae.temporal_layers_enabled():
            raise ValueError(
                f"init_from={init_from}: this point-map VAE was trained with temporal=false (no temporal layers); "
                "stage 2 trains only the temporal layers"
            )
        return vae

    def freeze_for_stage(self) -> None:
        self.pmap_vae.requires_grad_(False)
        for _, param in self.pmap_vae.temporal_parameters():
            param.requires_grad_(True)
