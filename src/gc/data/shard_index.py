"""A per-process cache of shard layouts: which samples a shard holds and where their members lie.

The training stream resamples each worker's shards again and again, and walking a shard's tar headers
costs about 8 us a member every visit (0.4 ms for a 24-frame clip, 2.4 ms for a 150-frame one; in image
mode, where a visit decodes 4 frames of a clip, that is up to 0.6 ms a frame). After one complete walk
of a shard, :class:`ShardIndexCache` keeps its layout: each sample's key, the offset and size of each
lazily read member, and the bytes of the small eagerly read ones (``meta.json``). A later visit opens the
file, checks that its size and modification time are unchanged (a rebuilt shard is walked again) and
rebuilds the samples from the layout, with no header reads.

Only shards walked to the end without an error are kept, so a corrupt shard is re-read (and its error
reported) every time. The cache is bounded by the number of members it holds (least recently used shards
are dropped first); ``max_members=0`` turns it off.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

from .tario import LazyMember

__all__ = ["DEFAULT_MAX_MEMBERS", "ShardIndexCache"]

DEFAULT_MAX_MEMBERS = 200_000  # ~150 bytes each: ~30 MB per process at most, plus the meta.json bytes

# one member of a sample's layout: (suffix, bytes) when read eagerly, (suffix, offset, size) when lazy
_Layout = tuple[str, tuple[tuple, ...]]


@dataclass(frozen=True)
class _Entry:
    size: int
    mtime_ns: int
    samples: tuple[_Layout, ...]
    members: int


def _identity(stream) -> tuple[int, int]:
    st = os.fstat(stream.fileno())
    return st.st_size, st.st_mtime_ns


class ShardIndexCache:
    """LRU of shard layouts keyed by url (one per process: DataLoader workers each have their own)."""

    def __init__(self, max_members: int = DEFAULT_MAX_MEMBERS) -> None:
        self.max_members = int(max_members)
        self._entries: OrderedDict[str, _Entry] = OrderedDict()
        self._members = 0
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def enabled(self) -> bool:
        return self.max_members > 0

    def samples(self, url: str, stream) -> list[dict] | None:
        """The samples of ``url`` rebuilt on the open ``stream``, or None when not cached (or changed on disk)."""
        entry = self._entries.get(url)
        if entry is None:
            self.misses += 1
            return None
        if _identity(stream) != (entry.size, entry.mtime_ns):
            self._drop(url)
            self.misses += 1
            return None
        self._entries.move_to_end(url)
        self.hits += 1
        out = []
        for key, members in entry.samples:
            sample = {"__key__": key, "__url__": url}
            for m in members:
                sample[m[0]] = m[1] if len(m) == 2 else LazyMember(stream, m[1], m[2])
            out.append(sample)
        return out

    def recording(self, url: str, stream, samples: Iterator[dict]) -> Iterator[dict]:
        """Pass ``samples`` (one shard's, in order) through; keep their layout if the shard ends cleanly."""
        identity = _identity(stream)
        layouts: list[_Layout] = []
        count = 0
        for sample in samples:
            members = []
            for suffix, value in sample.items():
                if suffix.startswith("__"):
                    continue
                if isinstance(value, LazyMember):
                    members.append((suffix, value.offset, value.size))
                elif isinstance(value, bytes):
                    members.append((suffix, value))
                else:  # not a layout we can rebuild: do not cache this shard
                    layouts = None
            if layouts is not None:
                layouts.append((sample["__key__"], tuple(members)))
                count += len(members)
            yield sample
        if layouts is not None and 0 < count <= self.max_members:
            self._store(url, _Entry(identity[0], identity[1], tuple(layouts), count))

    def _store(self, url: str, entry: _Entry) -> None:
        self._drop(url)
        self._entries[url] = entry
        self._members += entry.members
        while self._members > self.max_members and self._entries:
            self._drop(next(iter(self._entries)))

    def _drop(self, url: str) -> None:
        entry = self._entries.pop(url, None)
        if entry is not None:
            self._members -= entry.members
