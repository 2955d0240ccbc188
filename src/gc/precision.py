"""The trainer's numeric precision: each stage's default on GPUs, full fp32 on the CPU. No Lightning here.

``trainer.precision: null`` (every shipped trainer) means "the stage's default": ``stage.precision`` on a
GPU (the VAE stages: ``32-true``, their log-depth and mask heads and losses need fp32; the UNet stages:
``bf16-mixed``), ``32-true`` on the CPU. An explicit ``trainer.precision`` is kept, except a bf16 request on
the CPU, which is refused at start (see :data:`CPU_BF16_REASON`).
"""

from __future__ import annotations

__all__ = ["CPU_BF16_REASON", "resolve_precision", "uses_gpu"]

CPU_BF16_REASON = (
    "bf16 autocast on the CPU is not supported for training here: torch's CPU bf16 convolutions fall back to "
    "reference kernels, too slow to train (docs/training_choices.md); use trainer.precision=32-true on the CPU, "
    "or bf16-mixed on a GPU"
)


def uses_gpu(accelerator: str | None, cuda_available: bool) -> bool:
    """Whether ``trainer.accelerator`` runs on a CUDA device (``auto`` follows ``cuda_available``)."""
    name = str(accelerator or "auto").lower()
    return name in ("gpu", "cuda") or (name == "auto" and cuda_available)


def resolve_precision(requested: str | int | None, stage_default: str, on_gpu: bool) -> str:
    """The precision a run trains in.

    :param requested: ``trainer.precision`` (None: the stage's default).
    :param stage_default: ``stage.precision``, the stage's GPU precision.
    :param on_gpu: the run uses CUDA devices.
    :raises ValueError: a bf16 precision on the CPU, naming ``trainer.precision``.
    """
    if requested is None:
        return str(stage_default) if on_gpu else "32-true"
    requested = str(requested)
    if not on_gpu and "bf16" in requested:
        raise ValueError(f"trainer.precision={requested} on the CPU: {CPU_BF16_REASON}")
    return requested
