"""The shard schema v1 codec used by the writers; the implementation lives in :mod:`gcrafter.data.codec`
(one codec for writing and reading)."""

from gcrafter.data.codec import (
    JPEG_QUALITY,
    MAX_CODE,
    META_KEYS,
    PNG_COMPRESSION,
    SCHEMA_VERSION,
    CorruptMember,
    clip_key,
    decode_depth,
    decode_depth_png,
    decode_meta,
    decode_rgb_jpeg,
    depth_lut,
    depth_range,
    encode_depth,
    encode_depth_png,
    encode_meta,
    encode_rgb_jpeg,
    member,
    validate_meta,
)

__all__ = [
    "JPEG_QUALITY", "MAX_CODE", "META_KEYS", "PNG_COMPRESSION", "SCHEMA_VERSION", "CorruptMember", "clip_key",
    "decode_depth", "decode_depth_png", "decode_meta", "decode_rgb_jpeg", "depth_lut", "depth_range",
    "encode_depth", "encode_depth_png", "encode_meta", "encode_rgb_jpeg", "member", "validate_meta",
]
