"""UNet training, stage 1 (whole UNet, clips of 1-25 frames) and stage 2 (temporal layers only, 1-110 frames),
for the diffusion (``diff``) and the deterministic (``determ``) variant.

EDM objective (paper eq. unet_loss): ``log sigma ~ N(0.7, 1.6^2)``, ``z_t = z_pmap + sigma n``,
``lambda(sigma) = (sigma^2 + 1) / sigma^2``, ``D = c_skip z_t + c_out F([c_in z_t, z_video, z_prior]; c_noise)``.
The deterministic variant has the same target: ``D = -F([z_prior, z_video]; 1.6378)`` (EDM at sigma = 700,
so its weight is lambda(700) = 1 + 2e-6). Validation samples with 5 Euler steps over SVD's Karras sigmas
(diff; diffusers' scheduler, as at inference) or the one-shot pass (determ), decodes with the point-map VAE
(:mod:`gcrafter.models.pmap_recovery`, as at inference) and logs ``val/rel_p``, ``val/delta_p``, ``val/rel_d``,
``val/delta_d``. The Table 3 ablation (``latent_space=disparity``, no point-map VAE, DepthCrafter-style) diffuses
the SVD latent of the normalised disparity (repeated to 3 channels) instead, decodes it with the SVD decoder and
logs ``val/rel_d``, ``val/delta_d`` of the affine disparity protocol (Table 2's).
Networks: :mod:`gcrafter.tasks.unet_build`; inputs: :mod:`gcrafter.tasks.unet_inputs`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path

import torch

from gcrafter.data.targets import make_targets
from gcrafter.geometry import depth_to_points
from gcrafter.losses import edm_loss
from gcrafter.metrics import AffineDepthMetrics, PointMapMetrics
from gcrafter.models.conditioning import added_time_ids, decode_disparity_latents, latent_scaling_factor
from gcrafter.models.edm import DETERM_SIGMA, EDMDenoiser, sample_log_normal_sigma
from gcrafter.models.pmap_recovery import heads_to_points
from gcrafter.models.priors import prior_name
from gcrafter.models.temporal_chunks import decode_in_temporal_chunks
from gcrafter.models.unet import temporal_parameters
from gcrafter.tasks.visualize import first_clip_visuals

from .frozen_parts import build_clip, build_svd_vae, export_frozen
from .step_rng import PRIOR_STREAM, training_generator
from .task_base import TrainTask, describe_factory, plain
from .unet_build import PMAP_VAE_DIR, UNET_DIRS, build_unet, load_point_map_vae
from .unet_inputs import UNetInputs, make_unet_inputs

__all__ = ["UNetStage1Task", "UNetStage2Task", "UNetTask"]

log = logging.getLogger(__name__)

LATENT_SPACES = ("point_map", "disparity")


class UNetTask(TrainTask):
    """Shared training step, validation and export of both UNet stages.

    :param svd: ``svd`` config node (``dir``, or ``tiny_vae`` + ``tiny_image_encoder``).
    :param unet: ``unet`` config node (``pretrained`` DepthCrafter folder or ``tiny`` kwargs); stage 1 only.
    :param prior: a prior callable (``gcrafter.models.priors``) used when a clip has no stored prior; None = the
        no-prior ablation (8-channel diff UNet, zero prior latent for determ).
    :param variant: ``diff`` (EDM diffusion) or ``determ`` (one-shot deterministic).
    :param vae_from: point-map VAE source overriding ``init_from`` (latent-alignment ablation).
    :param use_stored_priors: use the shard's ``prior_*`` members when present.
    :param p_mean, p_std: EDM log-normal noise schedule.
    :param val_steps: Euler steps of the validation sampler (diff).
    :param gradient_checkpointing: checkpoint the UNet per resnet and transformer (gcrafter.models.checkpointing).
    :param chunk_size: frames per chunk of the frozen encoders (per-frame networks: memory only).
    :param decode_chunk_size: frames per temporal chunk of the decoders in validation and ``predict_points``,
        each chunk decoded as a clip of its own (the released ``decode_chunk_size``, 8).
    :param latent_space: ``point_map`` (the point-map VAE's latents) or ``disparity`` (Table 3 without a point-map
        VAE: the frozen SVD VAE's latents of the normalised disparity, target and prior alike).
    :param disparity_max_depth: depth cap of the affine disparity metrics (``disparity``), in units of the clip's
        mean depth.
    """

    stage = 1

    def __init__(
        self,
        svd: Mapping,
        unet: Mapping,
        prior: Callable | None,
        optimizer: Callable,
        scheduler: Callable | None = None,
        variant: str = "diff",
        vae_from: str | None = None,
        use_stored_priors: bool = True,
        p_mean: float = 0.7,
        p_std: float = 1.6,
        val_steps: int = 5,
        gradient_checkpointing: bool = False,
        chunk_size: int = 16,
        decode_chunk_size: int = 8,
        robust_disparity: bool = False,
        max_skipped_batches: int = 100,
        latent_space: str = "point_map",
        disparity_max_depth: float = 100.0,
        init_from: str | None = None,
    ):
        super().__init__(optimizer, scheduler, max_skipped_batches)
        if variant not in UNET_DIRS:
            raise ValueError(f"model.variant must be one of {sorted(UNET_DIRS)}, got {variant!r}")
        if latent_space not in LATENT_SPACES:
            raise ValueError(f"model.latent_space must be one of {list(LATENT_SPACES)}, got {latent_space!r}")
        if latent_space == "disparity" and vae_from:
            raise ValueError("model.latent_space=disparity uses no point-map VAE: leave model.vae_from null")
        self.save_hyperparameters({
            "stage": self.stage, "svd": plain(svd), "unet": plain(unet), "prior": prior_name(prior),
            "variant": variant, "vae_from": vae_from, "use_stored_priors": use_stored_priors, "p_mean": p_mean,
            "p_std": p_std, "val_steps": val_steps, "gradient_checkpointing": gradient_checkpointing,
            "chunk_size": chunk_size, "decode_chunk_size": decode_chunk_size, "robust_disparity": robust_disparity, "init_from": init_from,
            "latent_space": latent_space, "disparity_max_depth": disparity_max_depth,
            "optimizer": describe_factory(optimizer), "scheduler": describe_factory(scheduler),
        })
        self.variant, self.use_prior = variant, prior is not None
        self.use_stored_priors = bool(use_stored_priors)
        self.p_mean, self.p_std, self.val_steps = float(p_mean), float(p_std), int(val_steps)
        self.chunk_size, self.robust_disparity = int(chunk_size), bool(robust_disparity)
        self.decode_chunk_size = int(decode_chunk_size)
        if self.decode_chunk_size < 1:
            raise ValueError(f"model.decode_chunk_size must be >= 1, got {decode_chunk_size}")
        self.latent_space = latent_space
        exports: tuple = (init_from,)
        self.pmap_vae, self.vae_dir = None, None
        if latent_space == "point_map":
            self.pmap_vae, self.vae_dir = load_point_map_vae(vae_from, init_from)
            exports = (self.vae_dir.parent, init_from)
        # the frozen SVD parts exported beside the point-map VAE (what it was trained against) or with init_from
        self.svd_vae = build_svd_vae(svd, *exports)
        self.clip = build_clip(svd, *exports[::-1])
        if isinstance(prior, torch.nn.Module):
            prior.requires_grad_(False)
        object.__setattr__(self, "prior", prior)  # not a submodule: no prior weights in checkpoints or exports
        self.unet = build_unet(self.stage, unet, variant, self.use_prior, init_from, self.clip.embed_dim)
        object.__setattr__(self, "denoiser", EDMDenoiser(self.unet))  # a view of self.unet, not a second copy
        if gradient_checkpointing:
            self.unet.enable_gradient_checkpointing()
        self.freeze_for_stage()
        self.val_metrics = PointMapMetrics()
        self.val_disparity_metrics = AffineDepthMetrics(max_depth=disparity_max_depth)
        self.latest_visuals: dict[str, torch.Tensor] = {}
        log.info("UNet stage %d, variant %s, prior %s, %d input channels, %.1f M trainable parameters", self.stage,
                 variant, prior_name(prior), self.unet.config.in_channels,
                 sum(p.numel() for p in self.trainable_parameters()) / 1e6)

    # -- parameters -------------------------------------------------------------------------------------

    def freeze_for_stage(self) -> None:
        """Stage 1 trains the whole UNet; the SVD VAE, CLIP and point-map VAE stay frozen."""
        self.unet.requires_grad_(True)

    def trainable_parameters(self) -> list[torch.nn.Parameter]:
        return [p for p in self.unet.parameters() if p.requires_grad]

    def train(self, mode: bool = True):
        super().train(mode)
        for frozen in (self.svd_vae, self.clip, self.pmap_vae):
            if frozen is not None:
                frozen.eval()
        return self

    # -- forward ----------------------------------------------------------------------------------------

    def targets(self, batch: dict) -> dict:
        """:func:`make_targets` of the batch: ``batch["targets"]`` (the DataModule's), keys merged into the batch,
        or computed here."""
        for source in (batch.get("targets"), batch):
            if isinstance(source, dict) and "vae_input" in source and source["vae_input"].shape[2] == 4:
                return source
        return make_targets(batch, robust_disparity=self.robust_disparity)

    def encode(self, batch: dict, prior_generator: torch.Generator | None = None) -> tuple[dict, UNetInputs]:
        """Targets and UNet inputs of a batch; ``prior_generator`` (CPU): the online simulated prior's draws."""
        targets = self.targets(batch)
        inputs = make_unet_inputs(batch, targets, self.svd_vae, self.pmap_vae, self.clip, self.prior, self.use_prior,
                                  self.use_stored_priors, self.chunk_size, prior_generator)
        return targets, inputs

    def _time_ids(self, inputs: UNetInputs) -> torch.Tensor:
        return added_time_ids(inputs.target.shape[0], self.unet, dtype=inputs.target.dtype, device=inputs.target.device)

    def _prior_or_zeros(self, inputs: UNetInputs) -> torch.Tensor:
        return inputs.prior_latents if inputs.prior_latents is not None else torch.zeros_like(inputs.video_latents)

    @staticmethod
    def _condition(inputs: UNetInputs) -> torch.Tensor:
        """Channel conditioning of the diffusion UNet: video latents, then prior latents ``[B, T, 4 or 8, h, w]``."""
        if inputs.prior_latents is None:
            return inputs.video_latents
        return torch.cat([inputs.video_latents, inputs.prior_latents], dim=2)  # [B, T, 8, h, w]

    def denoise(self, x: torch.Tensor, sigma: torch.Tensor, inputs: UNetInputs) -> torch.Tensor:
        """Diffusion ``D(x; sigma)`` with the video (and prior) latents as channel conditioning."""
        return self.denoiser(x, sigma, self._condition(inputs), inputs.embeddings, self._time_ids(inputs))

    def predict_deterministic(self, inputs: UNetInputs) -> torch.Tensor:
        return self.denoiser.deterministic(self._prior_or_zeros(inputs), inputs.video_latents, inputs.embeddings,
                                           self._time_ids(inputs))

    def loss(self, inputs: UNetInputs, prefix: str, generator: torch.Generator | None = None):
        """EDM loss of one batch; returns ``(loss, metrics)``."""
        z = inputs.target  # [B, T, 4, h, w]
        B = z.shape[0]
        if self.variant == "determ":
            sigma = torch.full((B,), DETERM_SIGMA, device=z.device)
            denoised = self.predict_deterministic(inputs)
        else:
            sigma = sample_log_normal_sigma(B, self.p_mean, self.p_std, generator=generator).to(z.device)  # [B]
            gen_dev = generator.device if generator is not None else z.device
            noise = torch.randn(z.shape, generator=generator, device=gen_dev).to(z.device)
            denoised = self.denoise(z + sigma.view(B, 1, 1, 1, 1) * noise, sigma, inputs)
        loss, metrics = edm_loss(denoised.float(), z, sigma, prefix=prefix)
        metrics[f"{prefix}/loss"] = loss.detach()
        return loss, metrics

    @torch.no_grad()
    def sample(self, inputs: UNetInputs, generator: torch.Generator | None = None) -> torch.Tensor:
        """Predicted scaled latents ``[B, T, 4, h, w]``: 5-step Euler (diff, diffusers' scheduler as at inference) or the one-shot pass (determ)."""
        if self.variant == "determ":
            return self.predict_deterministic(inputs).float()
        return self.denoiser.sample(tuple(inputs.target.shape), self._condition(inputs).float(), inputs.embeddings,
                                    self._time_ids(inputs), self.val_steps, generator)

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scaled latents ``[B, T, 4, h, w]`` -> ``points [B, T, H, W, 3]``, ``mask [B, T, H, W]`` (per-frame focal);
        decoded in temporal chunks of ``decode_chunk_size`` frames, as at inference."""
        B, T = latents.shape[:2]
        z = latents.flatten(0, 1) / latent_scaling_factor(self.svd_vae)  # [B*T, 4, h, w]
        with torch.autocast(device_type=z.device.type, enabled=False):
            heads = decode_in_temporal_chunks(self.pmap_vae.decode, z.float(), T, self.decode_chunk_size)
            heads = torch.cat(heads, dim=1).unflatten(0, (B, T))  # [B, T, C+1, H, W]
        return heads_to_points(heads.float(), "decoupled", per_frame=True)

    @torch.no_grad()
    def decode_disparity(self, latents: torch.Tensor) -> torch.Tensor:
        """``latent_space=disparity``: scaled SVD latents ``[B, T, 4, h, w]`` -> disparity ``[B, T, H, W]`` in [0, 1]
        (up to the unknown scale and shift)."""
        B, T = latents.shape[:2]
        with torch.autocast(device_type=latents.device.type, enabled=False):
            disp = decode_in_temporal_chunks(lambda z, n: decode_disparity_latents(self.svd_vae, z, n),
                                             latents.flatten(0, 1).float(), T, self.decode_chunk_size)  # [B*T, H, W]
        return ((disp.unflatten(0, (B, T)) + 1.0) / 2.0).clamp(0.0, 1.0)

    @torch.no_grad()
    def predict_points(self, batch: dict, seed: int = 1000) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled point maps of a compact batch (what validation scores): ``points [B, T, H, W, 3]`` and ``mask
        [B, T, H, W]`` (bool); diffusion noise from a generator seeded with ``seed`` (the same every call)."""
        if self.pmap_vae is None:
            raise ValueError("model.latent_space=disparity predicts disparity only (no point-map VAE): it has no "
                             "point maps to score; its validation logs val/rel_d and val/delta_d")
        _, inputs = self.encode(batch, torch.Generator().manual_seed(seed))  # a simulated prior: the same every call
        gen = torch.Generator(device=inputs.target.device).manual_seed(seed)
        return self.decode(self.sample(inputs, generator=gen))

    # -- Lightning hooks --------------------------------------------------------------------------------

    def training_step(self, batch: dict, batch_idx: int):
        # the simulated prior's degradations from the (seed, rank, step) prior stream: ranks differ, resumes repeat
        _, inputs = self.encode(batch, training_generator(self, batch_idx, "cpu", PRIOR_STREAM))
        # sigma and noise from a generator seeded by (seed, rank, step): ranks differ, resumes draw the same
        loss, metrics = self.loss(inputs, "train", generator=training_generator(self, batch_idx, inputs.target.device))
        B = int(inputs.target.shape[0])
        self.log("train/loss", metrics.pop("train/loss"), on_step=True, prog_bar=True, batch_size=B)
        self.log_dict(metrics, on_step=True, batch_size=B)
        if self.use_prior:
            self.log("train/prior_stored_fraction", inputs.prior_stored / B, on_step=True, batch_size=B)
        if inputs.bad_prior_pixels:
            log.warning("step %d: %d non-finite prior points were masked out", self.global_step, inputs.bad_prior_pixels)
        return self.guard_loss(loss)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        # the same simulated prior and noise every validation, for each batch of the set whatever rank runs it
        index = int(batch.get("val_index", batch_idx))
        targets, inputs = self.encode(batch, torch.Generator().manual_seed(2000 + index))
        gen = torch.Generator(device=inputs.target.device).manual_seed(1000 + index)
        _, metrics = self.loss(inputs, "val", generator=gen)
        latents = self.sample(inputs, generator=gen)
        if self.pmap_vae is None:
            disparity = self.decode_disparity(latents)  # [B, T, H, W]
        else:
            points, pred_mask = self.decode(latents)  # [B, T, H, W, 3], [B, T, H, W]
        if not self.log_val_terms(metrics, batch, int(inputs.target.shape[0])):
            return  # a stand-in that keeps the ranks' batch counts equal
        if self.pmap_vae is None:
            self.val_disparity_metrics.update(disparity, targets["points"][..., 2].float(), targets["mask"],
                                              space="disparity")
            points = depth_to_points(1.0 / disparity.clamp_min(1e-3), batch["K"].float())  # shown, not scored
            pred_mask = torch.ones_like(targets["mask"])
        else:
            self.val_metrics.update(points.float(), targets["points"].float(), targets["mask"])
        if batch_idx == 0:
            self.latest_visuals = first_clip_visuals(targets, points, pred_mask)

    def on_validation_epoch_end(self) -> None:
        # compute() already synchronised the metric over ranks; sync_dist averages identical values
        self.log_video_metrics(self.val_disparity_metrics if self.pmap_vae is None else self.val_metrics,
                               sync_dist=True)

    # -- checkpoints ------------------------------------------------------------------------------------

    FROZEN_PREFIXES = ("svd_vae.", "clip.", "pmap_vae.")
    strict_loading = False  # checkpoints leave out the frozen networks (rebuilt from their sources on resume)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Drop the frozen SVD VAE, CLIP encoder and point-map VAE (several GB at full size) from checkpoints."""
        super().on_save_checkpoint(checkpoint)
        state = checkpoint.get("state_dict", {})
        for key in [k for k in state if k.startswith(self.FROZEN_PREFIXES)]:
            del state[key]

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        super().on_load_checkpoint(checkpoint)
        missing = [k for k in self.state_dict() if k not in checkpoint.get("state_dict", {})
                   and not k.startswith(self.FROZEN_PREFIXES)]
        if missing:
            raise KeyError(f"checkpoint lacks {len(missing)} UNet tensors (e.g. {missing[0]}): not a checkpoint of "
                           "this UNet stage")

    # -- export -----------------------------------------------------------------------------------------

    def export(self, out_dir: str | Path) -> Path:
        """Write ``point_map_vae/`` + ``unet_<variant>/`` (+ ``svd/``, the frozen tiny SVD parts) into ``out_dir``."""
        out_dir = Path(out_dir)
        self.unet.save_pretrained(out_dir / UNET_DIRS[self.variant])
        if self.pmap_vae is not None:
            self.pmap_vae.save_pretrained(out_dir / PMAP_VAE_DIR)
        if self.hparams["svd"].get("dir") is None:
            export_frozen(out_dir, self.svd_vae, self.clip)
        return out_dir / UNET_DIRS[self.variant]


class UNetStage1Task(UNetTask):
    """Stage 1: the whole UNet on short clips (paper: 1-25 frames), from DepthCrafter's UNet (widened)."""

    stage = 1


class UNetStage2Task(UNetTask):
    """Stage 2: only the temporal layers (temporal transformer blocks, temporal resnets, mixers), long clips
    (paper: 1-110 frames), from UNet stage 1's export (``init_from``), with gradient checkpointing."""

    stage = 2

    def freeze_for_stage(self) -> None:
        self.unet.requires_grad_(False)
        params = temporal_parameters(self.unet)
        if not params:
            raise ValueError("UNet stage 2: the UNet has no temporal layers to train")
        for _, p in params:
            p.requires_grad_(True)
