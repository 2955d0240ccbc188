"""Shard samples with lazy members, through a member index written when the shard is built.

``<shard>.tar.index.json`` (beside each shard; written when a shard is committed, or for existing shards by
``python -m data_prep index PATH``) lists each sample's key and, per member, its offset, size and CRC-32 in
the tar. With it a sample maps each suffix to a :class:`LazyMember` (``meta.json`` is read at once), so only
the frames a training window decodes are read, and a shuffle buffer holds offsets instead of every frame's
bytes (about 50 MB per 150-frame clip). Every member read checks the size and CRC-32 recorded in the index,
and the index must name the shard's byte size: a damaged shard or a stale index raises
:class:`~gcrafter.data.codec.CorruptMember` naming the file.

Image members (``.jpg``, ``.png``) are also checked for completeness once, when the index is written
(:func:`gcrafter.media.integrity.check_image_bytes`): the index says so (``"images": "checked"``) and lists
the members that failed (``"incomplete"``). A member read through such an index whose CRC-32 matches is
therefore known complete (:attr:`LazyMember.checked`), and decoding does not walk its structure again; the
incomplete ones, and every member of an older index or of a shard read whole, are checked when decoded.

A shard without an index (or not a local file) is read whole by webdataset's tar reader, with one warning
per shard. Errors go to the webdataset ``handler``, like ``tarfile_to_samples``.
"""

from __future__ import annotations

import json
import logging
import os
import tarfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from webdataset.tariterators import base_plus_ext, tarfile_samples

from gcrafter.media.integrity import check_image_bytes

from .codec import CorruptMember

__all__ = ["INDEX_SUFFIX", "LazyMember", "build_index", "index_path", "known_complete", "member_bytes", "tar_samples",
           "write_index"]

log = logging.getLogger(__name__)

INDEX_SUFFIX = ".index.json"
INDEX_SCHEMA = 1
EAGER_SUFFIXES = (".json",)  # members read at once (small, needed to pick frames)
IMAGE_SUFFIXES = (".jpg", ".png")  # members whose completeness the index records
_WARNED: set[str] = set()  # shards already reported as having no index (one warning each per process)


def index_path(shard: str | Path) -> Path:
    """``<shard>.index.json`` beside ``shard``."""
    shard = Path(shard)
    return shard.with_name(shard.name + INDEX_SUFFIX)


class LazyMember:
    """A member's bytes left in the open shard file until :meth:`read` (``os.pread``: no file position).

    ``checked``: the index found these bytes (the ones its CRC-32 names) to be a complete image.
    """

    __slots__ = ("checked", "crc", "name", "offset", "size", "stream")

    def __init__(self, stream, name: str, offset: int, size: int, crc: int, checked: bool = False) -> None:
        self.stream, self.name, self.offset, self.size, self.crc = stream, name, offset, size, crc
        self.checked = checked

    def read(self) -> bytes:
        data = os.pread(self.stream.fileno(), self.size, self.offset)
        if len(data) != self.size or zlib.crc32(data) != self.crc:
            raise CorruptMember(f"{self.stream.name}: member {self.name} ({len(data)} of {self.size} bytes at "
                                f"{self.offset}) does not match the CRC-32 of its index: the shard is damaged "
                                "(rebuild it) or was changed after indexing")
        return data

    def __len__(self) -> int:
        return self.size


def member_bytes(value) -> bytes:
    """The bytes of a sample value (reads a :class:`LazyMember`)."""
    return value.read() if isinstance(value, LazyMember) else value


def known_complete(value) -> bool:
    """True when a sample value is a :class:`LazyMember` whose index found it a complete image (its bytes are
    CRC-checked when read), so decoding need not check its structure again."""
    return isinstance(value, LazyMember) and value.checked


def build_index(tar_path: str | Path, shard_name: str | None = None) -> dict:
    """The member index of a tar: ``{"schema", "shard", "bytes", "samples": [[key, [[suffix, offset, size,
    crc32], ...]], ...], "images": "checked", "incomplete": {"<key>.<suffix>": reason}}``; samples are grouped
    by webdataset's rules (key = path up to the basename's first dot, suffix lower-cased); image members are
    checked for completeness. ``shard_name``: the name it will have (default: the file's)."""
    tar_path = Path(tar_path)
    samples: list = []
    incomplete: dict[str, str] = {}
    with open(tar_path, "rb") as f, tarfile.open(fileobj=f, mode="r:") as tar:
        for info in tar:
            key, suffix = base_plus_ext(info.name) if info.isfile() else (None, None)
            if key is None:
                continue
            if not samples or samples[-1][0] != key:
                samples.append([key, []])
            elif any(m[0] == suffix.lower() for m in samples[-1][1]):
                raise ValueError(f"{tar_path}: duplicate member {info.name}")
            data = os.pread(f.fileno(), info.size, info.offset_data)
            samples[-1][1].append([suffix.lower(), info.offset_data, info.size, zlib.crc32(data)])
            reason = check_image_bytes(data) if suffix.lower().endswith(IMAGE_SUFFIXES) else None
            if reason is not None:
                incomplete[f"{key}.{suffix.lower()}"] = reason
    return {"schema": INDEX_SCHEMA, "shard": shard_name or tar_path.name, "bytes": tar_path.stat().st_size,
            "samples": samples, "images": "checked", "incomplete": incomplete}


def write_index(tar_path: str | Path, shard: str | Path | None = None) -> Path:
    """Index ``tar_path`` into ``index_path(shard)`` (default: beside ``tar_path``), atomically."""
    dest = index_path(shard or tar_path)
    tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(build_index(tar_path, dest.name[: -len(INDEX_SUFFIX)]), separators=(",", ":")))
    os.replace(tmp, dest)
    return dest


def _indexed_samples(stream, url: str) -> tuple[list, dict[str, str] | None] | None:
    """``(samples, incomplete image members)`` of the open local shard's index (``incomplete`` is None when the
    index predates the image check), None when it has no index; CorruptMember if it is stale."""
    path = index_path(url)
    try:
        index = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except ValueError as exc:
        raise CorruptMember(f"{path}: not valid JSON ({exc}); rewrite it with python -m data_prep index") from exc
    size = os.fstat(stream.fileno()).st_size
    if index.get("schema") != INDEX_SCHEMA or index.get("bytes") != size:
        raise CorruptMember(f"{path}: index (schema {index.get('schema')}, {index.get('bytes')} bytes) does not "
                            f"describe {url} ({size} bytes): a shard cut short is rebuilt with python -m data_prep build "
                            "(the same command; complete shards are kept), an intact one re-indexed with "
                            "python -m data_prep index")
    return index["samples"], (index.get("incomplete", {}) if index.get("images") == "checked" else None)


def tar_samples(src: Iterable[dict], handler: Callable[[Exception], bool]) -> Iterator[dict]:
    """``{"url"}`` records -> samples ``{"__key__", "__url__", "<suffix>": bytes | LazyMember, ...}``.

    Samples never span shards. Errors go to ``handler`` (True = go on: with the next sample for a bad member
    of an indexed shard, with the next shard otherwise). An indexed shard's file is closed when its last
    sample is dropped.
    """
    for item in src:
        url = item["url"]
        stream = indexed = None
        try:
            if os.path.isfile(url):
                stream = open(url, "rb")
                indexed = _indexed_samples(stream, url)
        except Exception as exn:
            exn.args = exn.args + (url,)
            if not handler(exn):
                return
            continue
        if indexed is None:
            if stream is not None:
                stream.close()
                if url not in _WARNED:
                    _WARNED.add(url)
                    log.warning("%s has no member index: reading every member of it (python -m data_prep index "
                                "%s writes one)", url, Path(url).parent)
            yield from tarfile_samples([item], handler=handler)
            continue
        samples, incomplete = indexed
        for key, members in samples:
            try:
                sample = {"__key__": key, "__url__": url}
                for suffix, offset, size, crc in members:
                    name = f"{key}.{suffix}"
                    checked = incomplete is not None and suffix.endswith(IMAGE_SUFFIXES) and name not in incomplete
                    value = LazyMember(stream, name, offset, size, crc, checked)
                    sample[suffix] = value.read() if suffix.endswith(EAGER_SUFFIXES) else value
            except Exception as exn:
                exn.args = exn.args + (url,)
                if not handler(exn):
                    return
                continue
            yield sample
