"""Raw dataset (a :class:`~data_prep.readers.base.Reader`) -> schema-v1 shards + ``manifest.json``.

Steps: list sequences, cut non-overlapping clips of at most ``clip_len`` frames (image datasets: one frame
per sample), group whole clips into shards of about ``shard_frames`` frames (a pure function of the
sequence list, so reruns assign clips identically), then build the shards, in parallel over worker
processes that each write whole shards. Every frame is cover-resized and centre-cropped to
``height x width`` with exact intrinsics (depth by the mask-aware rule, :func:`cover_resize_frame`). A frame
whose loading fails (any exception, e.g.
:class:`CorruptFrame`) or that has no valid depth pixel is skipped, logged and counted by reason; its clip
is split at the gap, so no sample is ever written broken. A shard is written under a temporary name and
renamed when complete; a sidecar ``.build/<shard>.json`` records its fingerprint and hash, so a rerun
skips shards that are complete and verified and rebuilds the rest, giving the same bytes (with
``retry_skipped``, a shard that skipped frames is rebuilt too, so files repaired since are picked up).
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import re
import threading
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from data_prep.readers.base import CorruptFrame, RawFrame, Reader, SequenceRef, safe_name
from data_prep.shards.codec import JPEG_QUALITY, PNG_COMPRESSION, SCHEMA_VERSION
from data_prep.shards.manifest import read_manifest, sha256_file, write_json_atomic, write_manifest
from data_prep.shards.writer import AtomicShardWriter, ClipRecord, encode_clip, json_frame_id
from gcrafter.data.resample import crop_intrinsics_np, resample_depth, resample_rgb, zoom_crop
from gcrafter.data.tario import index_path, write_index
from gcrafter.geometry.cameras import intrinsics_ok

__all__ = ["BuildOptions", "BuildResult", "PlannedClip", "WorkerDied", "build", "cover_resize_frame", "plan_clips",
           "plan_shards"]

log = logging.getLogger(__name__)


class WorkerDied(RuntimeError):
    """A ``--workers`` process died mid-build (e.g. the out-of-memory killer); finished shards are kept."""


EMPTY_MASK = "empty_mask"  # skip reason: no valid depth pixel after resizing
MAX_EXAMPLES = 20  # skipped-frame examples kept per reason in the manifest


@dataclass(frozen=True)
class BuildOptions:
    """Build arguments (the ones that shape the output are recorded in the manifest)."""

    split: str = "train"
    clip_len: int = 150
    height: int = 320
    width: int = 640
    shard_frames: int = 1000
    workers: int = 1
    progress: bool = True
    retry_skipped: bool = False  # rebuild complete shards that skipped frames (their files repaired since)

    def validate(self) -> None:
        if not 1 <= self.clip_len <= 1000:
            raise ValueError(f"--clip-len must be in [1, 1000] (3-digit frame members), got {self.clip_len}")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"--height/--width must be positive, got {self.height}x{self.width}")
        if self.shard_frames < 1:
            raise ValueError(f"--shard-frames must be positive, got {self.shard_frames}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if not re.fullmatch(r"[A-Za-z0-9_]+", self.split):
            raise ValueError(f"--split must match [A-Za-z0-9_]+ (it prefixes shard names), got {self.split!r}")


@dataclass
class PlannedClip:
    """Frames ``[start, stop)`` (positions in ``seq.frame_ids``) of one sequence, before loading."""

    seq: SequenceRef
    name: str
    start: int
    stop: int
    video: bool

    @property
    def frames(self) -> int:
        return self.stop - self.start


@dataclass
class ShardResult:
    """What building one shard produced (``record`` is None for a shard left empty by skipped frames)."""

    name: str
    record: dict | None
    skipped: dict[str, int] = field(default_factory=dict)
    examples: dict[str, list[str]] = field(default_factory=dict)
    reused: bool = False


@dataclass
class BuildResult:
    manifest: dict
    built: int
    reused: int
    skipped: dict[str, int]
    skipped_inputs: list[dict] = field(default_factory=list)  # files/scenes the reader left out while listing


def plan_clips(reader: Reader, sequences: list[SequenceRef], clip_len: int) -> list[PlannedClip]:
    """Non-overlapping clips ``[st, min(st + clip_len, N))`` per video sequence; single frames otherwise."""
    clips: list[PlannedClip] = []
    seen: dict[str, str] = {}
    for seq in sequences:
        name = safe_name(seq.name).strip("/") or "seq"
        if name in seen:
            raise ValueError(
                f"{reader.name}: sequences {seen[name]!r} and {seq.name!r} map to the same key name {name!r}"
            )
        seen[name] = seq.name
        video = bool(seq.video and reader.video)
        step = clip_len if video else 1
        for st in range(0, len(seq.frame_ids), step):
            clips.append(PlannedClip(seq, name, st, min(st + step, len(seq.frame_ids)), video))
    return clips


def plan_shards(clips: list[PlannedClip], shard_frames: int) -> list[list[PlannedClip]]:
    """Group consecutive whole clips into shards of at least ``shard_frames`` frames (the last may be smaller)."""
    shards: list[list[PlannedClip]] = []
    current: list[PlannedClip] = []
    count = 0
    for clip in clips:
        current.append(clip)
        count += clip.frames
        if count >= shard_frames:
            shards.append(current)
            current, count = [], 0
    if current:
        shards.append(current)
    return shards


def _json_safe(obj):
    try:
        json.dumps(obj)
        return obj
    except TypeError:
        return repr(obj)


def build_args(reader: Reader, opts: BuildOptions) -> dict:
    """The arguments that determine the output (recorded in the manifest; ``--workers`` is not among them)."""
    return {
        "dataset": reader.name,
        "root": str(reader.root),
        "split": opts.split,
        "clip_len": opts.clip_len,
        "height": opts.height,
        "width": opts.width,
        "shard_frames": opts.shard_frames,
        "jpeg_quality": JPEG_QUALITY,
        "png_compression": PNG_COMPRESSION,
        "reader": f"{type(reader).__module__}.{type(reader).__qualname__}",
        "reader_options": _json_safe(dict(getattr(reader, "options", {}) or {})),
    }


def shard_fingerprint(args: dict, clips: list[PlannedClip]) -> str:
    """Hash of everything a shard's bytes depend on (not the raw root path)."""
    spec = {k: v for k, v in args.items() if k != "root"}
    spec["schema"] = SCHEMA_VERSION
    spec["clips"] = [
        [c.name, c.start, c.stop, c.video, [json_frame_id(i) for i in c.seq.frame_ids[c.start : c.stop]]]
        for c in clips
    ]
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def cover_resize_frame(frame: RawFrame, height: int, width: int) -> RawFrame:
    """Cover-resize + centre crop to ``height x width``: RGB area/bilinear, depth by the mask-aware rule of
    :func:`gcrafter.data.resample.resample_depth` (bilinear on smooth surfaces, never across a depth edge or
    with an invalid pixel; the mask is the nearest sample's), exact K. :class:`CorruptFrame` for intrinsics
    that are not finite with positive focal lengths (a reader's bad camera file: skipped and counted)."""
    if not intrinsics_ok(frame.K):
        raise CorruptFrame(f"frame {frame.frame_id}: intrinsics {np.asarray(frame.K).tolist()} must be "
                           "(fx, fy, cx, cy) in pixels, finite, with fx, fy > 0")
    h, w = frame.depth.shape
    crop = zoom_crop(h, w, height, width)
    depth = resample_depth(frame.depth.astype(np.float32, copy=False), crop, mask=frame.mask)  # [h, w], 0 = invalid
    K = crop_intrinsics_np(np.asarray(frame.K, dtype=np.float64).reshape(4), crop)
    return RawFrame(rgb=resample_rgb(frame.rgb, crop), depth=depth, mask=depth > 0, K=K, frame_id=frame.frame_id)


# --------------------------------------------------------------------------------------------- one shard


class _Skips:
    def __init__(self) -> None:
        self.counts: Counter = Counter()
        self.examples: dict[str, list[str]] = {}

    def add(self, reason: str, where: str, detail: str) -> None:
        self.counts[reason] += 1
        ex = self.examples.setdefault(reason, [])
        if len(ex) < MAX_EXAMPLES:
            ex.append(f"{where}: {detail}"[:300])
        log.warning("skipped frame %s (%s): %s", where, reason, detail)


def _clip_pieces(reader: Reader, clip: PlannedClip, opts: BuildOptions, skips: _Skips, on_frame):
    """Load, resize and yield runs of consecutive good frames of a planned clip as :class:`ClipRecord`."""
    dataset = reader.name
    run: list[RawFrame] = []
    run_ids: list = []
    run_start = clip.start

    def flush():
        if not run:
            return None
        extra = {}
        clip_meta = getattr(reader, "clip_meta", None)
        if callable(clip_meta):
            extra = clip_meta(clip.seq, list(run_ids))
        return ClipRecord(dataset, clip.name, run_start, list(run_ids), list(run), reader.metric, clip.video, extra)

    for pos in range(clip.start, clip.stop):
        fid = clip.seq.frame_ids[pos]
        where = f"{dataset}/{clip.seq.name}@{fid}"
        try:
            frame = cover_resize_frame(reader.load_frame(clip.seq, fid), opts.height, opts.width)
            reason = None if frame.mask.any() else EMPTY_MASK
            detail = "no valid depth pixel"
        except Exception as exc:  # any load/decode failure of one frame: skip and count, never crash
            reason, detail = type(exc).__name__, str(exc) or repr(exc)
        on_frame(1)
        if reason is not None:
            skips.add(reason, where, detail)
            piece = flush()
            if piece is not None:
                yield piece
            run, run_ids = [], []
            run_start = pos + 1
            continue
        run.append(frame)
        run_ids.append(fid)
    piece = flush()
    if piece is not None:
        yield piece


def _sidecar(path: Path) -> Path:
    return path.parent / ".build" / (path.name + ".json")


def _is_complete(path: Path, fingerprint: str, listed: dict | None = None, retry_skipped: bool = False) -> dict | None:
    """The sidecar of a finished, verified shard whose fingerprint matches; None otherwise (rebuild it).

    Verified: the file has the sidecar's size and SHA-256, or those of ``listed``, its record in the current
    manifest (a shard that ``data_prep prior`` rewrote with prior members, kept as it is). ``retry_skipped``:
    a shard that skipped frames is not complete (rebuilt, so files repaired since are picked up)."""
    side = _sidecar(path)
    if not side.exists():
        return None
    try:
        info = json.loads(side.read_text())
    except ValueError:
        return None
    if info.get("fingerprint") != fingerprint:
        return None
    record = info.get("record")
    if record is None:
        return info if not path.exists() and not (retry_skipped and info.get("skipped")) else None
    if not path.exists():
        return None
    size = path.stat().st_size
    sha = sha256_file(path) if size in (record["bytes"], (listed or {}).get("bytes")) else None
    if sha is None:
        return None
    if (size, sha) == (record["bytes"], record["sha256"]):
        if retry_skipped and info.get("skipped"):
            return None
    elif listed and (size, sha) == (listed.get("bytes"), listed.get("sha256")):
        info = {**info, "record": {k: listed[k] for k in ("name", "samples", "frames", "bytes", "sha256")}}
    else:
        return None
    if not index_path(path).exists():  # a shard built before member indexes: index it, keep it
        write_index(path)
    return info


def build_shard(reader: Reader, path: Path, clips: list[PlannedClip], fingerprint: str, opts: BuildOptions,
                on_frame=lambda n: None) -> ShardResult:
    """Write one shard (atomically) and its sidecar; returns its record and skipped-frame counts."""
    skips = _Skips()
    writer = AtomicShardWriter(path)
    try:
        for clip in clips:
            for piece in _clip_pieces(reader, clip, opts, skips, on_frame):
                writer.write(encode_clip(piece), len(piece.frames))
    except BaseException:
        writer.abort()
        raise
    if writer.samples:
        record = writer.commit()
    else:
        writer.abort()
        path.unlink(missing_ok=True)
        index_path(path).unlink(missing_ok=True)
        record = None
    result = ShardResult(path.name, record, dict(skips.counts), skips.examples)
    side = _sidecar(path)
    side.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(side, {"fingerprint": fingerprint, "record": record, "skipped": result.skipped,
                             "examples": result.examples})
    return result


# ------------------------------------------------------------------------------------------ worker pool

_WORKER: dict = {}


def _init_worker(reader: Reader, queue, opts: BuildOptions) -> None:
    cv2.setNumThreads(1)
    _WORKER.update(reader=reader, queue=queue, opts=opts)


def _run_task(task: tuple) -> ShardResult:
    path, clips, fingerprint = task
    queue = _WORKER["queue"]
    pending = [0]

    def on_frame(n: int) -> None:
        pending[0] += n
        if pending[0] >= 4:
            queue.put(pending[0])
            pending[0] = 0

    result = build_shard(_WORKER["reader"], path, clips, fingerprint, _WORKER["opts"], on_frame)
    if pending[0]:
        queue.put(pending[0])
    return result


def _run_pool(reader: Reader, tasks: list[tuple], opts: BuildOptions, bar: tqdm) -> list[ShardResult]:
    """Build ``tasks`` in ``opts.workers`` spawned processes, one shard each at a time. A worker that dies
    (killed: out of memory) raises :class:`WorkerDied` once the others stop (a ``multiprocessing.Pool`` would
    wait forever for its shard); an error or Ctrl-C starts no further shard. Finished shards are kept, so a
    rerun resumes."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    done = threading.Event()

    def drain() -> None:
        while not done.is_set() or not queue.empty():
            try:
                bar.update(queue.get(timeout=0.1))
            except Exception:  # queue.Empty, or the queue closed at shutdown
                continue

    thread = threading.Thread(target=drain, daemon=True)
    thread.start()
    todo, running = list(reversed(tasks)), {}
    results, lost = [], []
    try:
        with ProcessPoolExecutor(min(opts.workers, len(tasks)), mp_context=ctx, initializer=_init_worker,
                                 initargs=(reader, queue, opts)) as pool:
            try:
                while todo and len(running) < opts.workers:  # no shard waits queued: nothing to cancel later
                    task = todo.pop()
                    running[pool.submit(_run_task, task)] = task[0].name
                while running:
                    finished, _ = wait(running, return_when=FIRST_COMPLETED)
                    for future in finished:
                        name = running.pop(future)
                        try:
                            results.append(future.result())
                        except BrokenProcessPool:
                            lost.append(name)
                        if todo and not lost:
                            task = todo.pop()
                            running[pool.submit(_run_task, task)] = task[0].name
            except BaseException:  # a worker's error (a full disk) or Ctrl-C: the running shards end, no new one
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    finally:
        done.set()
        thread.join(timeout=5)
    if lost:
        lost += [task[0].name for task in todo]
        raise WorkerDied(f"a build worker process died (killed, e.g. out of memory) with {len(lost)} shards "
                         f"unfinished ({', '.join(sorted(lost)[:3])}{', ...' if len(lost) > 3 else ''} in "
                         f"{tasks[0][0].parent}); the {len(results)} shards finished are kept: rerun the same "
                         "command to resume (with fewer --workers if memory ran out)")
    return results


# ------------------------------------------------------------------------------------------------ build


def _cleanup(dataset_dir: Path, split: str, keep: set[str]) -> None:
    """Remove temporaries of interrupted runs and shards of this split that the current plan does not have."""
    for tmp in [*dataset_dir.glob(".*.tmp-*"), *dataset_dir.glob(".build/.*.tmp-*")]:
        tmp.unlink(missing_ok=True)
    for tar in dataset_dir.glob(f"{split}-*.tar"):
        if re.fullmatch(rf"{re.escape(split)}-\d{{6}}\.tar", tar.name) and tar.name not in keep:
            log.warning("removing %s: not part of the current build plan", tar)
            tar.unlink()
            _sidecar(tar).unlink(missing_ok=True)
            index_path(tar).unlink(missing_ok=True)


def build(reader: Reader, out_root: str | Path, opts: BuildOptions) -> BuildResult:
    """Build ``<out_root>/<reader.name>/<split>-%06d.tar`` and ``manifest.json``; see the module docstring.

    ``reader.check_layout()`` is called first (a :class:`LayoutError` propagates to the caller).
    """
    opts.validate()
    reader.check_layout()
    sequences = reader.sequences()
    clips = plan_clips(reader, sequences, opts.clip_len)
    if not clips:
        raise ValueError(f"{reader.name}: no frames found for split {opts.split!r} under {reader.root}")
    shards = plan_shards(clips, opts.shard_frames)
    dataset_dir = Path(out_root) / reader.name
    dataset_dir.mkdir(parents=True, exist_ok=True)
    old = read_manifest(dataset_dir)  # checked before the work, not after it (a damaged one is a ValueError)
    if old is not None and old.get("dataset") not in (None, reader.name):
        raise ValueError(f"{dataset_dir / 'manifest.json'} belongs to dataset {old.get('dataset')!r}, not {reader.name!r}")
    listed = {r["name"]: r for r in (old or {}).get("shards", []) if r.get("split") == opts.split}
    args = build_args(reader, opts)
    names = [f"{opts.split}-{i:06d}.tar" for i in range(len(shards))]
    _cleanup(dataset_dir, opts.split, set(names))

    results: dict[str, ShardResult] = {}
    tasks = []
    for name, shard_clips in zip(names, shards):
        path = dataset_dir / name
        fp = shard_fingerprint(args, shard_clips)
        info = _is_complete(path, fp, listed.get(name), opts.retry_skipped)
        if info is not None:
            results[name] = ShardResult(name, info["record"], info.get("skipped", {}), info.get("examples", {}), True)
        else:
            tasks.append((path, shard_clips, fp))
    reused = len(results)
    total = sum(c.frames for _, cl, _ in tasks for c in cl)
    if reused:
        log.info("%s/%s: %d of %d shards complete and verified, skipping them", reader.name, opts.split, reused,
                 len(names))
    with tqdm(total=total, unit="frame", desc=f"{reader.name}/{opts.split}", disable=not opts.progress,
              dynamic_ncols=True) as bar:
        if opts.workers == 1 or len(tasks) <= 1:
            for path, shard_clips, fp in tasks:
                res = build_shard(reader, path, shard_clips, fp, opts, bar.update)
                results[res.name] = res
        else:
            for res in _run_pool(reader, tasks, opts, bar):
                results[res.name] = res

    ordered = [results[n] for n in names]
    skipped: Counter = Counter()
    examples: dict[str, list[str]] = {}
    for res in ordered:
        skipped.update(res.skipped)
        for reason, ex in res.examples.items():
            examples.setdefault(reason, []).extend(ex)
    examples = {k: v[:MAX_EXAMPLES] for k, v in sorted(examples.items())}
    records = [r.record for r in ordered if r.record is not None]
    skipped_inputs = [{"input": what, "reason": why} for what, why in reader.skipped]
    manifest = write_manifest(
        dataset_dir, dataset=reader.name, split=opts.split, build_args=args, shards=records, skipped=dict(skipped),
        skipped_examples=examples, skipped_inputs=skipped_inputs, video=bool(reader.video),
        metric=bool(reader.metric), height=opts.height, width=opts.width,
        prior=(old or {}).get("prior") if not tasks else None,
    )
    if tasks and old and old.get("prior"):
        log.warning("%s: %d shards rebuilt without the priors that `data_prep prior` stored; rerun it",
                    reader.name, len(tasks))
    return BuildResult(manifest, built=len(tasks), reused=reused, skipped=dict(skipped), skipped_inputs=skipped_inputs)
