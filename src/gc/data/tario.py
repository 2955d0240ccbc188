"""A fast tar member reader for the training stream (drop-in for ``wds.tarfile_to_samples``).

Python's ``tarfile`` spends ~0.25 ms parsing each member header, which for 150-frame clips (300 members of
which a window decodes a few) costs more than decoding the frames. This reader parses the ustar headers
our shards use (plus PAX ``path`` records and GNU long names) with a few slices, verifies each header's
checksum, and hands ``{fname, data}`` records to webdataset's own ``url_opener`` and ``group_by_keys``.
Errors (bad checksum, truncation) go to the webdataset ``handler``, like ``tarfile_to_samples``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

from webdataset.tariterators import group_by_keys, url_opener

__all__ = ["iter_tar_members", "tar_samples"]

_BLOCK = 512
_ZERO = b"\0" * _BLOCK


class TarFormatError(ValueError):
    """A tar header is malformed or the archive ends inside a member."""


def _field(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "surrogateescape")


def _octal(raw: bytes) -> int:
    text = raw.split(b"\0", 1)[0].strip()
    if raw[:1] == b"\x80":  # GNU base-256 for large sizes
        return int.from_bytes(raw[1:], "big")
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


def iter_tar_members(stream) -> Iterator[tuple[str, bytes]]:
    """``(name, data)`` of the regular files of a tar stream, in archive order (one loop, few calls: this
    runs for every member of every shard)."""
    read = stream.read
    long_name: str | None = None
    while True:
        header = read(_BLOCK)
        if len(header) != _BLOCK or header == _ZERO:
            if header and header != _ZERO:
                raise TarFormatError(f"archive truncated inside a header ({len(header)} bytes)")
            return
        stored = _octal(header[148:156])
        if stored != sum(header) - sum(header[148:156]) + 256:
            raise TarFormatError("tar header checksum mismatch; the shard is corrupt")
        size = _octal(header[124:136])
        padded = size + (-size) % _BLOCK
        block = read(padded)
        if len(block) != padded:
            raise TarFormatError(f"archive truncated inside member {_field(header[:100])!r} "
                                 f"({len(block)} of {padded} bytes)")
        data = block[:size] if padded != size else block
        kind = header[156:157]
        if kind == b"x":
            long_name = _pax_path(data) or long_name
            continue
        if kind == b"L":
            long_name = _field(data)
            continue
        if kind in (b"g", b"K"):
            continue
        name = long_name
        long_name = None
        if name is None:
            name = header[:100].split(b"\0", 1)[0].decode("utf-8", "surrogateescape")
            if header[257:262] == b"ustar" and header[345:346] != b"\0":
                name = _field(header[345:500]) + "/" + name
        if kind in (b"0", b"\0", b"7"):
            yield name, data


def _expand(sources: Iterable[dict], handler: Callable[[Exception], bool]) -> Iterator[dict]:
    for source in sources:
        url = source["url"]
        try:
            for name, data in iter_tar_members(source["stream"]):
                yield {"fname": name, "data": data, "__url__": url}
        except Exception as exn:
            exn.args = exn.args + (url,)
            if not handler(exn):
                return
        finally:
            close = getattr(source.get("stream"), "close", None)
            if close is not None:
                close()
        yield {}  # end of shard: samples never span shards


def tar_samples(src: Iterable[dict], handler: Callable[[Exception], bool]) -> Iterator[dict]:
    """``{"url"}`` records -> samples ``{"__key__", "__url__", "<suffix>": bytes, ...}`` (wds grouping)."""
    return group_by_keys(_expand(url_opener(src, handler=handler), handler), handler=handler)
