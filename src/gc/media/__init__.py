"""Media inputs shared by inference, evaluation, poses and training: image integrity, frame reading."""

from .integrity import (
    CorruptImageError,
    check_image_bytes,
    check_image_file,
    image_format,
    verify_image_bytes,
)

__all__ = ["CorruptImageError", "check_image_bytes", "check_image_file", "image_format", "verify_image_bytes"]
