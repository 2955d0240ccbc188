"""Inference: windowed stitching, loading released or trained checkpoints, the video-to-point-map pipeline."""

from .components import Components, load_components
from .pipeline import GeometryCrafterPipeline, InferenceOptions, InferenceResult, ResultChunk
from .resize import processing_size
from .sources import FrameFolderSource, InputError, TensorSource, VideoFileSource, open_source
from .stitching import LatentStitcher, WindowPlan, plan_windows

__all__ = [
    "Components",
    "FrameFolderSource",
    "GeometryCrafterPipeline",
    "InferenceOptions",
    "InferenceResult",
    "InputError",
    "LatentStitcher",
    "ResultChunk",
    "TensorSource",
    "VideoFileSource",
    "WindowPlan",
    "load_components",
    "open_source",
    "plan_windows",
    "processing_size",
]
