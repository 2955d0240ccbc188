"""WebDataset streams of schema-v1 shards: training (resampled, mixed, batched in the workers) and validation.

Training, per DataLoader worker (``rank`` and ``world_size`` are captured in the main process):

1. each dataset's shard list is split by rank, then by worker (disjoint shards whenever there are enough;
   otherwise the split falls back to a coarser level and logs it), and resampled with
   ``wds.ResampledShards(deterministic=True)`` seeded by ``(seed, rank, worker, epoch)`` (as is every other
   draw of the stream; a resumed run skips the batches already trained on, see :meth:`TrainStream.__iter__`);
2. tars are expanded into raw samples by :func:`gcrafter.data.tario.tar_samples` (members left in the
   shard through its member index until decoded);
3. the weights are shares of training frames: every frame (image mode) or clip (clip mode, where all
   clips of a batch have the same ``T``) first draws its dataset with probability ``weight / sum``, then a
   random entry of that dataset's buffer of still-encoded samples (its weight's share of
   ``shuffle_buffer``, at least one sample). Clip mode draws one ``T`` per batch from ``num_frames`` and a
   random ``T``-frame window per clip (clips shorter than ``T`` wait in the buffer for a smaller ``T``);
   image mode fills the buffer with ``frames_per_clip`` frames of each sample (all of a shorter one).
   Only the chosen frames are decoded.

Batches leave the workers with uint8 RGB and depth codes (:func:`gcrafter.data.decode.finish_depth`).
A sample that fails to decode is skipped with a logged warning and counted in :data:`SKIPPED` (one counter
per process); every batch carries ``data_skipped = (worker id, that worker's count)`` so that the training
task can log the sum over workers (``train/data_skipped``).
"""

from __future__ import annotations

import logging
import math
import random
from collections import Counter
from dataclasses import dataclass

import webdataset as wds
from torch.utils.data import IterableDataset, get_worker_info

from .decode import BatchBuffer, decode_into, has_priors, sample_meta
from .tario import tar_samples

__all__ = ["SKIPPED", "SkipCounter", "Source", "TrainStream", "ValStream", "split_urls"]

log = logging.getLogger(__name__)

MAX_CONSECUTIVE_FAILURES = 1000  # broken samples in a row before a stream gives up (a systematic problem)
MAX_EMPTY_SHARDS = 200  # shards in a row without a readable sample before a stream gives up
MAX_REDRAWS = 1000  # clip mode: dataset draws in a row without a clip of T frames before a stream gives up


class SkipCounter:
    """Counts skipped samples by reason, per process (each DataLoader worker has its own)."""

    def __init__(self) -> None:
        self.counts: Counter = Counter()

    def add(self, reason: str, where: str, detail: object = "") -> None:
        self.counts[reason] += 1
        log.warning("skipped sample %s (%s): %s [%d skipped so far in this process: %s]", where, reason, detail,
                    sum(self.counts.values()), dict(self.counts))

    def total(self) -> int:
        return sum(self.counts.values())

    def reset(self) -> None:
        self.counts.clear()


SKIPPED = SkipCounter()


@dataclass(frozen=True)
class Source:
    """One dataset's shards and its mixing weight."""

    name: str
    urls: tuple[str, ...]
    weight: float = 1.0


def split_urls(urls: tuple[str, ...], rank: int, world_size: int, worker: int, num_workers: int,
               name: str = "") -> tuple[str, ...]:
    """This (rank, worker)'s disjoint share of ``urls``; coarser shares (logged) when there are too few."""
    if len(urls) >= world_size * num_workers:
        return urls[rank * num_workers + worker :: world_size * num_workers]
    if len(urls) >= world_size:
        log.info("%s: %d shards < %d ranks x %d workers: workers of a rank share its shards", name, len(urls),
                 world_size, num_workers)
        return urls[rank::world_size]
    log.warning("%s: %d shards < %d ranks: ranks resample the same shards (independent seeds)", name, len(urls),
                world_size)
    return urls


class _Guard:
    """Stops a stream that only produces broken shards instead of spinning forever."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.empty = 0

    def urls(self, src):
        for item in src:
            self.empty += 1
            if self.empty > MAX_EMPTY_SHARDS:
                raise RuntimeError(f"{self.name}: {MAX_EMPTY_SHARDS} shards in a row gave no readable sample "
                                   f"(last {item['url']}); the shards are empty or corrupt")
            yield item

    def samples(self, src):
        for s in src:
            self.empty = 0
            yield s


def _tar_handler(exn: Exception) -> bool:
    """webdataset handler: log, count and continue (a truncated or unreadable tar)."""
    SKIPPED.add("tar_error", str(exn.args[-1]) if exn.args else "?", repr(exn))
    return True


def _read_tars(src):
    """Stream stage: shard urls -> raw samples (member index or webdataset's reader, counted errors)."""
    return tar_samples(src, _tar_handler)


def _where(sample: dict) -> str:
    return f"{sample.get('__url__', '?')}:{sample.get('__key__', '?')}"


def _frame_count(sample: dict) -> int | None:
    """Frames of a raw sample, or None (counted, logged) when its ``meta.json`` is broken."""
    try:
        return len(sample_meta(sample)["frame_ids"])
    except Exception as exc:  # bad meta.json: counted like any corrupt sample
        SKIPPED.add(type(exc).__name__, _where(sample), exc)
        return None


@dataclass
class _Job:
    """One clip of a batch to decode: a raw sample, the frame positions, the zoom."""

    sample: dict
    positions: list[int]
    zoom: float


class _Filler:
    """Decodes jobs into a :class:`BatchBuffer`, replacing broken ones; counts and logs every failure."""

    def __init__(self, out_size, priors: str) -> None:
        self.out_size = tuple(out_size) if out_size is not None else None
        self.priors = priors
        self.failures = 0

    def size(self, job: _Job) -> tuple[int, int]:
        if self.out_size is not None:
            return self.out_size
        meta = sample_meta(job.sample)
        return int(meta["height"]), int(meta["width"])

    def wants_priors(self, jobs: list[_Job]) -> bool:
        if self.priors == "ignore":
            return False
        return all(has_priors(j.sample, j.positions) for j in jobs)

    def fill(self, jobs: list[_Job], next_job, T: int) -> dict | None:
        """Decode ``jobs`` (``B`` of them) into one batch; ``next_job(priors)`` supplies replacements for broken
        ones (``None``: the batch shrinks instead; ``None`` is returned if nothing decodes)."""
        B = len(jobs)
        priors = self.wants_priors(jobs)
        buf = BatchBuffer(B, T, *self.size(jobs[0]), priors=priors)
        b, queue = 0, list(reversed(jobs))
        while b < B:
            if not queue and next_job is None:
                break
            job = queue.pop() if queue else next_job(priors)
            try:
                decode_into(job.sample, job.positions, buf, b, job.zoom)
            except Exception as exc:  # a corrupt sample must never end a long job
                self.failures += 1
                SKIPPED.add(type(exc).__name__, _where(job.sample), exc)
                if self.failures >= MAX_CONSECUTIVE_FAILURES:
                    raise RuntimeError(f"{MAX_CONSECUTIVE_FAILURES} samples in a row failed to decode; last: "
                                       f"{_where(job.sample)}: {exc}") from exc
                continue
            self.failures = 0
            b += 1
        if b == 0:
            return None
        batch = buf.batch(b)  # the rows decoded
        worker = get_worker_info()
        # plain ints (no device copy): this worker's id and its running count of skipped samples
        batch["data_skipped"] = (worker.id if worker is not None else -1, SKIPPED.total())
        return batch


class TrainStream(IterableDataset):
    """Infinite training batches; see the module docstring. All arguments are plain values.

    ``mode``: ``"image"`` (batches ``[B, 1, ...]``) or ``"clip"`` (``[B, T, ...]``, ``T`` uniform in
    ``num_frames`` per batch). ``zoom_range``: random-resize factors (``(1, 1)`` = off). ``priors``:
    ``"auto"`` (decode when every clip of a batch has them), ``"require"`` (skip clips without) or
    ``"ignore"``.
    """

    def __init__(
        self,
        sources: list[Source],
        mode: str = "image",
        num_frames: tuple[int, int] = (1, 1),
        batch_size: int = 8,
        frames_per_clip: int = 4,
        out_size: tuple[int, int] | None = None,
        zoom_range: tuple[float, float] = (1.0, 1.0),
        shuffle_buffer: int = 16,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        priors: str = "auto",
    ) -> None:
        super().__init__()
        if mode not in ("image", "clip"):
            raise ValueError(f"mode must be 'image' or 'clip', got {mode!r}")
        if not sources:
            raise ValueError("TrainStream needs at least one Source")
        if priors not in ("auto", "require", "ignore"):
            raise ValueError(f"priors must be 'auto', 'require' or 'ignore', got {priors!r}")
        t0, t1 = int(num_frames[0]), int(num_frames[1])
        if not 1 <= t0 <= t1:
            raise ValueError(f"num_frames must be [T_min, T_max] with 1 <= T_min <= T_max, got {list(num_frames)}")
        z0, z1 = float(zoom_range[0]), float(zoom_range[1])
        if not 1.0 <= z0 <= z1:
            raise ValueError(f"random_resize must be [min, max] with 1 <= min <= max, got {list(zoom_range)}")
        self.sources, self.mode, self.num_frames = list(sources), mode, (t0, t1)
        self.batch_size, self.frames_per_clip = int(batch_size), max(1, int(frames_per_clip))
        self.out_size, self.zoom_range, self.shuffle_buffer = out_size, (z0, z1), max(1, int(shuffle_buffer))
        self.seed, self.rank, self.world_size, self.priors = int(seed), int(rank), int(world_size), priors
        self._weights = [float(src.weight) for src in self.sources]
        if not all(w > 0 and math.isfinite(w) for w in self._weights):
            raise ValueError(f"dataset weights must be positive, got {[(s.name, s.weight) for s in self.sources]}")
        self.epoch = 0  # the epoch of this copy's first pass (set by the loader in the main process)
        self.skip_batches = 0  # batches of that epoch already trained on (a resumed run), skipped undecoded
        self._iters = 0  # passes made by this copy (a persistent worker's copy makes one per epoch)

    def _worker(self) -> tuple[int, int]:
        info = get_worker_info()
        return (info.id, info.num_workers) if info is not None else (0, 1)

    def _source(self, src: Source, worker: int, num_workers: int, seed: int):
        urls = split_urls(src.urls, self.rank, self.world_size, worker, num_workers, src.name)
        guard = _Guard(src.name)
        shards = wds.ResampledShards(list(urls), seed=seed, deterministic=True, worker_seed=lambda: 0,
                                     empty_check=True)
        pipe = wds.DataPipeline(shards, guard.urls, _read_tars, guard.samples)
        return iter(pipe)

    def position(self, worker: int, num_workers: int) -> tuple[int, int]:
        """``(epoch, batches to skip)`` of this copy's next pass for ``worker`` of ``num_workers``: the
        DataLoader takes batches from its workers in turn, so worker ``w`` made every ``num_workers``-th of
        the ``skip_batches`` already trained on, from the ``w``-th."""
        if self._iters:
            return self.epoch + self._iters, 0
        return self.epoch, len(range(worker, self.skip_batches, num_workers))

    def __iter__(self):
        """One pass: batches drawn from a stream seeded by ``(seed, rank, worker, epoch)``, so ranks and workers
        draw different streams, and a run resumed in the middle of an epoch draws what the uninterrupted run
        would have drawn (the batches already trained on are drawn again without decoding and dropped; a
        sample that failed to decode among them may shift the stream)."""
        worker, num_workers = self._worker()
        epoch, skip = self.position(worker, num_workers)
        self._iters += 1
        base = [self.seed, self.rank, worker, epoch]
        rng = random.Random(wds.utils.make_seed(*base))
        streams = [self._source(s, worker, num_workers, wds.utils.make_seed(*base, i))
                   for i, s in enumerate(self.sources)]
        if self.priors == "require":
            streams = [self._with_priors(s) for s in streams]
        filler = _Filler(self.out_size, self.priors)
        if self.mode == "clip":
            return self._clip_batches(streams, filler, rng, skip)
        return self._image_batches(streams, filler, rng, skip)

    def _pick(self, rng: random.Random) -> int:
        """The dataset of the next frame (image mode) or clip (clip mode): index ``i`` with probability
        ``weight_i / sum(weights)``, so the weights are shares of the training frames."""
        return rng.choices(range(len(self.sources)), self._weights)[0]

    def _pool_size(self, i: int, per_sample: int) -> int:
        """Buffer of dataset ``i`` (samples in clip mode, frames in image mode): its weight's share of
        ``shuffle_buffer`` samples, at least one sample."""
        share = self.shuffle_buffer * self._weights[i] / sum(self._weights)
        return max(per_sample, math.ceil(share * per_sample))

    @staticmethod
    def _with_priors(samples):
        for s in samples:
            n = _frame_count(s)
            if n is not None and has_priors(s, list(range(n))):
                yield s
            elif n is not None:
                SKIPPED.add("no_prior", _where(s), "priors='require' but the sample has no prior members")

    def _zoom(self, rng: random.Random) -> float:
        z0, z1 = self.zoom_range
        return z0 if z0 == z1 else rng.uniform(z0, z1)

    def _clip_batches(self, streams: list, filler: _Filler, rng: random.Random, skip: int = 0):
        """Batches of ``T``-frame windows; each clip's dataset is drawn by weight (:meth:`_pick`), then a random
        clip of at least ``T`` frames from that dataset's buffer."""
        pools: list[list[tuple[dict, int]]] = [[] for _ in streams]  # per dataset: (raw sample, frames)
        sizes = [self._pool_size(i, 1) for i in range(len(streams))]
        cap = max(self.batch_size, 4)  # clips kept beyond the buffer while waiting for a smaller T

        def usable(entry: tuple[dict, int], T: int, priors: bool | None) -> bool:
            return entry[1] >= T and (not priors or has_priors(entry[0], list(range(entry[1]))))

        def pull(i: int) -> None:
            while True:
                sample = next(streams[i])
                n = _frame_count(sample)
                if n is None:
                    continue
                if n < self.num_frames[0]:
                    SKIPPED.add("too_short", _where(sample), f"{n} frames < num_frames[0]={self.num_frames[0]}")
                    continue
                pools[i].append((sample, n))
                return

        def job(T: int, priors: bool | None = None) -> _Job:
            for _ in range(MAX_REDRAWS):
                i = self._pick(rng)
                pool = pools[i]
                while len(pool) < sizes[i]:
                    pull(i)
                for _ in range(cap + 1):
                    fits = [k for k, e in enumerate(pool) if usable(e, T, priors)]
                    if fits:
                        sample, n = pool.pop(fits[rng.randrange(len(fits))])
                        return self._window(sample, n, T, rng)
                    pull(i)
                    if len(pool) > sizes[i] + cap:
                        old, _ = pool.pop(0)
                        SKIPPED.add("too_short", _where(old),
                                    f"clip shorter than every recent T (num_frames={list(self.num_frames)})")
                # this dataset has no clip of T frames among its recent ones: draw the dataset again
            raise RuntimeError(f"no dataset of {[s.name for s in self.sources]} supplied a clip of {T} frames"
                               f"{' with priors' if priors else ''} in {MAX_REDRAWS} draws; lower num_frames "
                               f"(now {list(self.num_frames)}) or rebuild with a longer --clip-len")

        while True:
            T = rng.randint(*self.num_frames)
            jobs = [job(T) for _ in range(self.batch_size)]
            if skip:
                skip -= 1
                continue
            yield filler.fill(jobs, lambda priors, T=T: job(T, priors), T)

    def _window(self, sample: dict, n: int, T: int, rng: random.Random) -> _Job:
        start = rng.randint(0, n - T)
        return _Job(sample, list(range(start, start + T)), self._zoom(rng))

    def _image_batches(self, streams: list, filler: _Filler, rng: random.Random, skip: int = 0):
        """Batches of single frames; each frame's dataset is drawn by weight (:meth:`_pick`), then a random
        frame from that dataset's buffer, which each sample fills with ``frames_per_clip`` of its frames
        (all of them when it has fewer): a dataset stored one frame per sample is drawn as often as one
        stored as long clips."""
        pools: list[list[tuple[dict, int]]] = [[] for _ in streams]  # per dataset: (raw sample, frame position)
        sizes = [self._pool_size(i, self.frames_per_clip) for i in range(len(streams))]

        def job(priors: bool | None = None) -> _Job:
            while True:
                i = self._pick(rng)
                refs = pools[i]
                while len(refs) < sizes[i]:
                    sample = next(streams[i])
                    n = _frame_count(sample)
                    if n is not None:
                        refs.extend((sample, p) for p in rng.sample(range(n), min(self.frames_per_clip, n)))
                k = rng.randrange(len(refs))
                refs[k], refs[-1] = refs[-1], refs[k]
                sample, p = refs.pop()
                if not priors or has_priors(sample, [p]):
                    return _Job(sample, [p], self._zoom(rng))

        while True:
            jobs = [job() for _ in range(self.batch_size)]
            if skip:
                skip -= 1
                continue
            yield filler.fill(jobs, job, 1)


class ValStream(IterableDataset):
    """A fixed validation set: shards in order, no shuffle or resampling, the first ``clips`` clips (per source)
    of at least ``T`` frames, window = their first ``T`` frames, no augmentation. Sources take turns (the first
    clip of every source, then the second, ...), so a ``limit_val_batches`` cut still covers every dataset. Use
    with ``num_workers=0``.

    The set's batches are numbered in that order (``batch["val_index"]``, which seeds a task's validation noise,
    so the scores do not depend on the number of ranks) and dealt out to the ranks: rank ``r`` of ``w`` takes
    batches ``r, r + w, r + 2w, ...``, so each batch is scored once over all ranks. Every rank runs
    ``ceil(n / w)`` batches (a sharded model's forward needs every rank, and Lightning syncs what every rank
    logs): a rank left short by the last round, or by a batch of which nothing decoded, runs a copy of one of its
    batches (the set's first when it has none) marked ``batch["val_pad"] = True``, which tasks run and do not score.
    """

    def __init__(self, sources: list[Source], num_frames: int = 1, clips: int = 4, batch_size: int = 1,
                 out_size: tuple[int, int] | None = None, priors: str = "auto", rank: int = 0,
                 world_size: int = 1) -> None:
        super().__init__()
        self.sources, self.T, self.clips = list(sources), max(1, int(num_frames)), int(clips)
        self.batch_size, self.out_size, self.priors = max(1, int(batch_size)), out_size, priors
        self.rank, self.world_size = int(rank), max(1, int(world_size))
        if not 0 <= self.rank < self.world_size:
            raise ValueError(f"ValStream: rank must be in [0, world_size={self.world_size}), got {self.rank}")

    def _source_jobs(self, src: Source):
        taken = short = 0
        pipe = wds.DataPipeline(wds.SimpleShardList(list(src.urls)), _read_tars)
        for sample in pipe:
            if taken >= self.clips:
                break
            n = _frame_count(sample)
            if n is None:  # unreadable: counted in SKIPPED
                continue
            if n < self.T:
                short += 1
                continue
            taken += 1
            yield _Job(sample, list(range(self.T)), 1.0)
        if short:
            log.warning("%s: validation passed over %d clips shorter than its %d frames (data.val_frames)", src.name,
                        short, self.T)
        if taken < self.clips:
            log.info("%s: validation found %d clips of >= %d frames (asked for %d)", src.name, taken, self.T,
                     self.clips)

    def _jobs(self):
        live = [self._source_jobs(src) for src in self.sources]
        while live:  # one clip of each source per round
            for jobs in list(live):
                job = next(jobs, None)
                if job is None:
                    live.remove(jobs)
                else:
                    yield job

    def _groups(self):
        """The set's batches as lists of still-encoded jobs, in order."""
        jobs = self._jobs()
        while batch_jobs := [j for _, j in zip(range(self.batch_size), jobs)]:
            yield batch_jobs

    def __iter__(self):
        filler = _Filler(self.out_size, "ignore" if self.priors == "ignore" else "auto")
        rank, world = self.rank, self.world_size
        first, last_good, ran, n = None, None, 0, 0  # the set's first batch (encoded), this rank's latest decoded one
        for i, group in enumerate(self._groups()):
            n = i + 1
            first = group if i == 0 else first
            if i % world != rank:
                continue  # another rank's batch: its encoded bytes are passed over
            batch = filler.fill(group, None, self.T)
            if batch is None:
                continue  # nothing of it decoded (counted and logged); a stand-in follows at the end
            batch["val_index"] = i
            last_good = batch
            ran += 1
            yield batch
        if world == 1:
            return
        owed = -(-n // world) - ran  # every rank runs ceil(n / w) batches
        if owed and last_good is None and first is not None:  # none of its own: the set's first batch stands in
            last_good = filler.fill(first, None, self.T)
            if last_good is not None:
                last_good["val_index"] = 0
        if owed and last_good is None:
            log.error("validation rank %d: no batch to run (none of its %d decoded), so it runs fewer than the other "
                      "ranks, and a sharded model would wait for it", rank, owed)
            return
        for _ in range(owed):
            yield _pad(last_good)


def _pad(batch: dict) -> dict:
    """A stand-in that keeps the ranks' validation batch counts equal: ``batch`` again, to be run, not scored."""
    return {**batch, "val_pad": True}
