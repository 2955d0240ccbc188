"""Media inputs shared by inference, evaluation, poses and training: image integrity and the frame reader."""

from .frames import (
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    FrameFolderSource,
    FrameSource,
    InputError,
    TensorSource,
    VideoFileSource,
    image_files,
    open_source,
    read_frames,
    read_image,
)
from .integrity import (
    CorruptImageError,
    check_image_bytes,
    check_image_file,
    image_format,
    verify_image_bytes,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "CorruptImageError",
    "FrameFolderSource",
    "FrameSource",
    "InputError",
    "TensorSource",
    "VideoFileSource",
    "check_image_bytes",
    "check_image_file",
    "image_files",
    "image_format",
    "open_source",
    "read_frames",
    "read_image",
    "verify_image_bytes",
]
