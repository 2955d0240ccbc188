"""Shard schema v1 writing: codec (re-exported from :mod:`gcrafter.data.codec`), clip encoder, atomic shard
writer and ``manifest.json``."""

from .codec import clip_key, decode_depth, depth_range, encode_depth, member
from .manifest import read_manifest, sha256_file, shard_record, write_manifest
from .writer import AtomicShardWriter, ClipRecord, encode_clip

__all__ = [
    "AtomicShardWriter",
    "ClipRecord",
    "clip_key",
    "decode_depth",
    "depth_range",
    "encode_clip",
    "encode_depth",
    "member",
    "read_manifest",
    "sha256_file",
    "shard_record",
    "write_manifest",
]
