"""A fast tar reader for the training stream (drop-in for ``wds.tarfile_to_samples``), with lazy members.

Python's ``tarfile`` spends ~0.25 ms parsing each member header; for 150-frame clips (300 members, of
which a window decodes a few) that costs more than decoding the frames, and holding every member's bytes
in the shuffle buffer costs ~50 MB per clip. This reader parses the ustar headers our shards use (plus PAX
``path`` records and GNU long names) with a few slices and verifies each header's checksum. On a seekable
(local) shard it does not read member data at all: a sample maps each suffix to a :class:`LazyMember`
(offset and size in the open file) that is read only when that frame is decoded; ``meta.json`` is read
at once. Members are grouped into samples with webdataset's rules (``group_by_keys``: key = path up to the
first dot of the basename) and shards are opened with webdataset's ``url_opener``. Errors (bad checksum,
truncation, duplicate members) go to the webdataset ``handler``, like ``tarfile_to_samples``.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Iterable, Iterator

from webdataset.tariterators import url_opener

__all__ = ["LazyMember", "TarFormatError", "iter_tar_members", "member_bytes", "tar_samples"]

_BLOCK = 512
_ZERO = b"\0" * _BLOCK
EAGER_SUFFIXES = (".json",)  # members read at once (small, needed to pick frames)


class TarFormatError(ValueError):
    """A tar header is malformed or the archive ends inside a member."""


class LazyMember:
    """A member's bytes left in the shard file until :meth:`read` (the file stays open while referenced).

    Reads use ``os.pread``, so they never move the file position of the tar iteration.
    """

    __slots__ = ("offset", "size", "stream")

    def __init__(self, stream, offset: int, size: int) -> None:
        self.stream, self.offset, self.size = stream, offset, size

    def read(self) -> bytes:
        data = os.pread(self.stream.fileno(), self.size, self.offset)  # positional: the iteration's offset stays
        if len(data) != self.size:
            raise TarFormatError(f"member at offset {self.offset}: read {len(data)} of {self.size} bytes")
        return data

    def __len__(self) -> int:
        return self.size


def member_bytes(value) -> bytes:
    """The bytes of a sample value (reads a :class:`LazyMember`)."""
    return value.read() if isinstance(value, LazyMember) else value


def _field(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "surrogateescape")


def _header_name(header: bytes) -> str:
    """A member's path from its 512-byte header (ustar prefix joined when present)."""
    name = _field(header[:100])
    if header[257:262] == b"ustar" and header[345:346] != b"\0":
        name = _field(header[345:500]) + "/" + name
    return name


def _octal(raw: bytes) -> int:
    if raw[:1] == b"\x80":  # GNU base-256 for large sizes
        return int.from_bytes(raw[1:], "big")
    text = raw.split(b"\0", 1)[0].strip()
    return int(text, 8) if text else 0


def _pax_path(data: bytes) -> str | None:
    """The ``path`` record of a PAX extended header, if any."""
    pos, path = 0, None
    while pos < len(data):
        space = data.index(b" ", pos)
        length = int(data[pos:space])
        key, _, value = data[space + 1 : pos + length - 1].partition(b"=")
        if key == b"path":
            path = value.decode("utf-8", "surrogateescape")
        pos += length
    return path


def _file_size(stream) -> int | None:
    """Size of a seekable local file stream, or None (then members are read eagerly)."""
    try:
        if not stream.seekable():
            return None
        return os.fstat(stream.fileno()).st_size
    except (AttributeError, OSError, io.UnsupportedOperation):
        return None


def _lazy_members(stream, size_limit: int) -> Iterator[tuple[str, bytes | LazyMember]]:
    """Walk a local tar with ``os.pread`` (one 512-byte read per header, no seeks, no buffer refills).

    Headers are checked for the ustar magic and a valid size (a corrupt or misaligned header fails these);
    whole-shard integrity is what the manifest's SHA-256 is for.
    """
    fd = stream.fileno()
    pos, long_name = 0, None
    while True:
        header = os.pread(fd, _BLOCK, pos)
        if len(header) != _BLOCK or header == _ZERO:
            if header and header != _ZERO:
                raise TarFormatError(f"archive truncated inside a header ({len(header)} bytes)")
            return
        if header[257:262] != b"ustar":  # the full checksum costs 6 us a header in Python: check the magic
            raise TarFormatError(f"no ustar header at offset {pos}; the shard is corrupt or misaligned")
        try:
            size = _octal(header[124:136])
        except ValueError:
            raise TarFormatError(f"bad size field in the tar header at offset {pos}; the shard is corrupt") from None
        padded = size + (-size) % _BLOCK
        pos += _BLOCK
        if pos + padded > size_limit:
            raise TarFormatError(f"archive truncated inside member {_field(header[:100])!r} "
                                 f"({size_limit - pos} of {padded} bytes)")
        kind = header[156:157]
        name = long_name if long_name is not None else _header_name(header)
        if kind in (b"0", b"\0", b"7"):
            long_name = None
            if name.endswith(EAGER_SUFFIXES):
                yield name, os.pread(fd, size, pos)
            else:
                yield name, LazyMember(stream, pos, size)
        elif kind == b"x":
            long_name = _pax_path(os.pread(fd, size, pos)) or long_name
        elif kind == b"L":
            long_name = _field(os.pread(fd, size, pos))
        else:
            long_name = None
        pos += padded


def iter_tar_members(stream, lazy: bool = False) -> Iterator[tuple[str, bytes | LazyMember]]:
    """``(name, data)`` of the regular files of a tar stream, in archive order.

    ``lazy=True`` on a seekable local file yields :class:`LazyMember` for every member except ``*.json``
    (read at once) without reading member data. One loop with few calls: this runs for every member of
    every shard.
    """
    size_limit = _file_size(stream) if lazy else None
    if size_limit is not None:
        yield from _lazy_members(stream, size_limit)
        return
    read = stream.read
    long_name: str | None = None
    while True:
        header = read(_BLOCK)
        if len(header) != _BLOCK or header == _ZERO:
            if header and header != _ZERO:
                raise TarFormatError(f"archive truncated inside a header ({len(header)} bytes)")
            return
        if _octal(header[148:156]) != sum(header) - sum(header[148:156]) + 256:
            raise TarFormatError("tar header checksum mismatch; the shard is corrupt")
        size = _octal(header[124:136])
        padded = size + (-size) % _BLOCK
        kind = header[156:157]
        name = long_name if long_name is not None else _header_name(header)
        block = read(padded)
        if len(block) != padded:
            raise TarFormatError(f"archive truncated inside member {name!r} ({len(block)} of {padded} bytes)")
        data = block[:size] if padded != size else block
        if kind == b"x":
            long_name = _pax_path(data) or long_name
            continue
        if kind == b"L":
            long_name = _field(data)
            continue
        long_name = None
        if kind in (b"0", b"\0", b"7"):
            yield name, data


def _samples_of(members: Iterator[tuple[str, bytes]], url: str) -> Iterator[dict]:
    """Group consecutive members into samples the way ``wds.tariterators.group_by_keys`` does: the key is the
    path up to the first dot of the basename, the suffix the rest (lower-cased); a repeated suffix raises."""
    current: dict | None = None
    for name, data in members:
        slash = name.rfind("/") + 1
        dot = name.find(".", slash)
        if dot < 0:
            continue
        key, suffix = name[:dot], name[dot + 1 :].lower()
        if current is None or key != current["__key__"]:
            if current is not None:
                yield current
            current = {"__key__": key, "__url__": url}
        if suffix in current:
            raise ValueError(f"{name}: duplicate file name in tar file {url}")
        current[suffix] = data
    if current is not None:
        yield current


def tar_samples(src: Iterable[dict], handler: Callable[[Exception], bool], lazy: bool = True) -> Iterator[dict]:
    """``{"url"}`` records -> samples ``{"__key__", "__url__", "<suffix>": bytes | LazyMember, ...}``.

    Samples never span shards. Opening is webdataset's ``url_opener``; errors go to ``handler`` (True = go on
    with the next shard, after the complete samples read so far). A lazily read shard's file is closed when
    its last sample is dropped.
    """
    for source in url_opener(src, handler=handler):
        url, stream = source["url"], source["stream"]
        keep_open = lazy and _file_size(stream) is not None
        try:
            yield from _samples_of(iter_tar_members(stream, lazy=keep_open), url)
        except Exception as exn:
            exn.args = exn.args + (url,)
            if not handler(exn):
                return
        finally:
            if not keep_open:
                close = getattr(stream, "close", None)
                if close is not None:
                    close()
