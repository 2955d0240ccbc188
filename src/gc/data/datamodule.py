"""``ShardDataModule``: the LightningDataModule of every training stage (plain-value arguments, Hydra-ready).

Training batches come from :class:`~gcrafter.data.stream.TrainStream` (resampled, mixed, batched inside
the workers), with exactly ``epoch_batches`` batches per epoch on every rank; validation batches from a
fixed :class:`~gcrafter.data.stream.ValStream`, dealt out to the ranks. After the batch reaches the device,
``on_after_batch_transfer`` makes depth from the handed-over codes (:func:`~gcrafter.data.decode.finish_depth`),
makes ``rgb`` contiguous and adds ``batch["targets"] = make_targets(batch, representation)`` (see
:mod:`gcrafter.data.targets`); the compact keys of the batch contract stay as they are.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence

import lightning as L
import torch
import torch.distributed as dist
import webdataset as wds
from torch.utils.data import DataLoader

from .shards import ShardsNotFound, dataset_is_video, dataset_manifest, list_shards
from .stream import Source, TrainStream, ValStream
from .targets import REPRESENTATIONS, make_targets

__all__ = ["ShardDataModule"]

log = logging.getLogger(__name__)


class _EpochLoader(wds.WebLoader):
    """``wds.WebLoader`` that tells the stream where training stands each time an epoch starts: the epoch
    (its seeds) and the batches of it already trained on (a resumed run), from ``position()``; without it
    the epoch counts the passes from 0."""

    def __init__(self, dataset: TrainStream, position=None, **kw) -> None:
        super().__init__(dataset, **kw)
        self.stream = dataset
        self.position = position
        self.passes = 0

    def __iter__(self):
        epoch, done = self.position() if self.position is not None else (self.passes, 0)
        self.passes += 1
        self.stream.epoch, self.stream.skip_batches, self.stream._iters = int(epoch), int(done), 0
        return super().__iter__()

    def stop_workers(self) -> None:
        """Shut down the persistent worker processes of the wrapped ``DataLoader`` now. Lightning does this at
        the end of a fit for a ``DataLoader`` it is handed, not for one inside a ``wds.WebLoader``; left alive,
        they outlive the run, and the next job of a Hydra multirun forks copies whose clean-up fails."""
        for step in self.pipeline:
            it = getattr(step, "_iterator", None) if isinstance(step, DataLoader) else None
            if it is not None:
                step._iterator = None
                if hasattr(it, "_shutdown_workers"):  # a multi-process iterator
                    it._shutdown_workers()


def _as_is(batch):
    """The loader's ``collate_fn``: batches leave the stream complete (no per-key conversion walk)."""
    return batch


def _weights(datasets) -> dict[str, float]:
    if isinstance(datasets, str):
        return {datasets: 1.0}
    if isinstance(datasets, Mapping):
        out = {str(k): float(v) for k, v in datasets.items()}
    elif isinstance(datasets, Sequence):
        out = {str(k): 1.0 for k in datasets}
    else:
        raise ValueError(f"datasets must be a name, a list of names or a {{name: weight}} mapping, got {datasets!r}")
    if not out:
        raise ValueError("datasets is empty: name at least one shard set")
    for k, v in out.items():
        if not v > 0:
            raise ValueError(f"datasets.{k}: weight must be > 0, got {v}")
    return out


def _pair(value, name: str, cast=int) -> tuple | None:
    if value is None:
        return None
    if isinstance(value, (int, float)):
        return cast(value), cast(value)
    vals = [cast(v) for v in value]
    if len(vals) != 2:
        raise ValueError(f"{name} must be a pair [a, b], got {list(value)}")
    return vals[0], vals[1]


class ShardDataModule(L.LightningDataModule):
    """Schema-v1 shards -> batches of the contract in :mod:`gcrafter.data.targets`.

    Args:
        root: shard root holding ``<dataset>/<split>-*.tar`` (``paths.data_dir``).
        datasets: ``{name: weight}`` (mixing weights), a list of names (equal weights) or one name.
        mode: ``"image"`` (single frames), ``"clip"`` (``T``-frame windows) or ``"auto"`` (image iff
            ``num_frames == [1, 1]``). Clip mode uses only video datasets (manifest ``video: true``).
        num_frames: ``[T_min, T_max]``; one ``T`` is drawn per batch.
        batch_size: clips per batch (per device).
        num_workers: DataLoader workers of the training loader.
        frames_per_clip: image mode: frames drawn from each decoded clip.
        resolution: ``[H, W]`` fixed cover-resize of the stored frames (e.g. ``[64, 128]``), None = stored.
        random_resize: ``[min, max]`` zoom of the random-resize augmentation (``[1, 1]`` = off).
        representation: ``decoupled`` or ``cuboid`` (for ``make_targets``).
        robust_disparity: ``make_targets`` normalises disparity as the released pipeline normalises the prior's
            (``gcrafter.geometry.normalize_disparity``) instead of by the valid pixels' min and max.
        epoch_batches: training batches per epoch on every rank.
        shuffle_buffer: raw (encoded) samples in each worker's shuffle buffer.
        seed: base seed of the streams (combined with rank, worker and epoch).
        split / val_split: shard name prefixes; a dataset without ``val_split`` shards validates on the
            first clips of its ``split`` shards.
        val_clips: validation clips per dataset; val_frames: their ``T`` (default ``num_frames[1]``);
        val_batch_size: default ``batch_size``.
        priors: ``auto`` | ``require`` | ``ignore`` (prior members ``NNN.prior.png``).
        build_synthetic: ``f(root)`` that builds ``<root>/synthetic`` when missing (the quickstart config
            passes ``data_prep.synthetic.ensure_synthetic_shards`` with its size); None = shards exist.
    """

    def __init__(
        self,
        root: str,
        datasets=("synthetic",),
        mode: str = "auto",
        num_frames=(1, 1),
        batch_size: int = 8,
        num_workers: int = 2,
        frames_per_clip: int = 4,
        resolution=None,
        random_resize=(1.0, 1.0),
        representation: str = "decoupled",
        robust_disparity: bool = False,
        epoch_batches: int = 1000,
        shuffle_buffer: int = 16,
        seed: int = 0,
        split: str = "train",
        val_split: str = "val",
        val_clips: int = 4,
        val_frames: int | None = None,
        val_batch_size: int | None = None,
        priors: str = "auto",
        build_synthetic: Callable[[str], object] | None = None,
        persistent_workers: bool = True,
        prefetch_factor: int = 2,
        pin_memory: bool | None = None,
    ) -> None:
        super().__init__()
        self.root = str(root)
        self.weights = _weights(datasets)
        self.num_frames = _pair(num_frames, "num_frames")
        if not 1 <= self.num_frames[0] <= self.num_frames[1]:
            raise ValueError(f"num_frames must be [T_min, T_max] with 1 <= T_min <= T_max, got {list(num_frames)}")
        if mode == "auto":
            mode = "image" if self.num_frames == (1, 1) else "clip"
        if mode not in ("image", "clip"):
            raise ValueError(f"mode must be 'image', 'clip' or 'auto', got {mode!r}")
        if representation not in REPRESENTATIONS:
            raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")
        if batch_size < 1 or epoch_batches < 1:
            raise ValueError(f"batch_size and epoch_batches must be >= 1, got {batch_size}, {epoch_batches}")
        self.mode = mode
        self.batch_size, self.num_workers, self.frames_per_clip = int(batch_size), int(num_workers), frames_per_clip
        self.resolution = _pair(resolution, "resolution")
        self.random_resize = _pair(random_resize, "random_resize", float)
        self.representation, self.robust_disparity = representation, bool(robust_disparity)
        self.epoch_batches, self.shuffle_buffer, self.seed = int(epoch_batches), int(shuffle_buffer), int(seed)
        self.split, self.val_split, self.val_clips = split, val_split, int(val_clips)
        self.val_frames = int(val_frames) if val_frames is not None else (
            self.num_frames[1] if mode == "clip" else 1)
        self.val_batch_size = int(val_batch_size or batch_size)
        self.priors = priors
        if build_synthetic is not None and not callable(build_synthetic):
            raise ValueError("build_synthetic must be a callable f(root) (e.g. data_prep.synthetic."
                             f"ensure_synthetic_shards, _partial_: true in Hydra) or null, got {build_synthetic!r}")
        self.build_synthetic = build_synthetic
        self.persistent_workers, self.prefetch_factor = bool(persistent_workers), int(prefetch_factor)
        self._train_loader: _EpochLoader | None = None
        self.pin_memory = torch.cuda.is_available() if pin_memory is None else bool(pin_memory)
        self.train_sources: list[Source] | None = None
        self.val_sources: list[Source] | None = None

    # ------------------------------------------------------------------------------------------ setup

    def prepare_data(self) -> None:
        """Build the synthetic shards on first use (rank 0 only, under Lightning)."""
        if self.build_synthetic is not None and "synthetic" in self.weights:
            self.build_synthetic(self.root)

    def setup(self, stage: str | None = None) -> None:
        if self.train_sources is not None:
            return
        if self.build_synthetic is not None and "synthetic" in self.weights:
            self.build_synthetic(self.root)  # no-op when prepare_data already built them
        train, val = [], []
        for name, weight in self.weights.items():
            urls = tuple(list_shards(self.root, name, self.split))
            if self.mode == "clip" and dataset_is_video(dataset_manifest(self.root, name), urls) is False:
                log.info("%s: image dataset, not used in clip mode", name)
                continue
            train.append(Source(name, urls, weight))
            try:
                val_urls = tuple(list_shards(self.root, name, self.val_split))
            except ShardsNotFound:
                log.info("%s: no %s-*.tar shards, validating on the first clips of %s", name, self.val_split,
                         self.split)
                val_urls = urls
            val.append(Source(name, val_urls, weight))
        if not train:
            raise ValueError(f"clip mode needs a video dataset, but {list(self.weights)} are all image datasets "
                             "(manifest video: false); use mode=image or add video datasets")
        self.train_sources, self.val_sources = train, val

    def _rank_world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.global_rank), int(trainer.world_size)
        if dist.is_available() and dist.is_initialized():
            return dist.get_rank(), dist.get_world_size()
        if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
            return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
        return 0, 1

    # ------------------------------------------------------------------------------------- loaders

    def train_stream(self) -> TrainStream:
        """The training ``IterableDataset`` of this rank (for tests and benchmarks)."""
        self.setup("fit")
        rank, world = self._rank_world()
        return TrainStream(
            self.train_sources, mode=self.mode, num_frames=self.num_frames, batch_size=self.batch_size,
            frames_per_clip=self.frames_per_clip, out_size=self.resolution, zoom_range=self.random_resize,
            shuffle_buffer=self.shuffle_buffer, seed=self.seed, rank=rank, world_size=world, priors=self.priors,
        )

    def _training_position(self) -> tuple[int, int]:
        """``(epoch, batches of it already trained on)`` from the attached trainer (restored on resume):
        ``global_step x accumulate_grad_batches`` batches in all, ``epoch_batches`` (or the trainer's limit)
        per epoch. ``(passes so far, 0)`` without a trainer."""
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            self._passes = getattr(self, "_passes", -1) + 1
            return self._passes, 0
        per_epoch = getattr(trainer, "num_training_batches", None)
        per_epoch = self.epoch_batches if not per_epoch or per_epoch == float("inf") else int(per_epoch)
        batches = int(getattr(trainer, "global_step", 0)) * int(getattr(trainer, "accumulate_grad_batches", 1) or 1)
        epoch = int(getattr(trainer, "current_epoch", 0))
        return epoch, max(0, min(batches - epoch * per_epoch, per_epoch))

    def train_dataloader(self):
        workers = self.num_workers
        extra = {"persistent_workers": self.persistent_workers, "prefetch_factor": self.prefetch_factor} if workers else {}
        loader = _EpochLoader(self.train_stream(), self._training_position, batch_size=None, num_workers=workers,
                              pin_memory=self.pin_memory, collate_fn=_as_is, **extra)
        if self._train_loader is not None:  # reloaded: the previous loader's workers go first
            self._train_loader.stop_workers()
        self._train_loader = loader
        return loader.with_epoch(self.epoch_batches).with_length(self.epoch_batches, silent=True)

    def teardown(self, stage: str) -> None:
        """End of a fit: the training loader's persistent workers stop with it (:meth:`_EpochLoader.stop_workers`)."""
        if stage == "fit" and self._train_loader is not None:
            self._train_loader.stop_workers()
            self._train_loader = None

    def val_stream(self) -> ValStream:
        """The validation ``IterableDataset`` of this rank: its share of the fixed set (:class:`ValStream`)."""
        self.setup("validate")
        rank, world = self._rank_world()
        return ValStream(self.val_sources, num_frames=self.val_frames, clips=self.val_clips,
                         batch_size=self.val_batch_size, out_size=self.resolution, priors=self.priors, rank=rank,
                         world_size=world)

    def val_dataloader(self):
        return DataLoader(self.val_stream(), batch_size=None, num_workers=0, pin_memory=self.pin_memory,
                          collate_fn=_as_is)

    # -------------------------------------------------------------------------------------- device

    def on_after_batch_transfer(self, batch, dataloader_idx: int):
        """On the device: depth from the handed-over codes, then ``batch["targets"] = make_targets(batch, ...)``."""
        if isinstance(batch, dict) and ("depth" in batch or "depth_codes" in batch) and "targets" not in batch:
            batch["rgb"] = batch["rgb"].contiguous()  # [B, T, 3, H, W]
            batch["targets"] = make_targets(batch, self.representation, self.robust_disparity)
        return batch
