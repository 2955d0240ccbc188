"""GPU execution modes of the inference networks: SDPA attention, and residency for the memory-lean mode.

- :func:`use_sdpa_attention` sets diffusers' ``AttnProcessor2_0`` (PyTorch's ``scaled_dot_product_attention``:
  flash or memory-efficient kernels on CUDA, no ``[tokens, tokens]`` matrix in memory) on every attention layer.
- :func:`resident` keeps a network on the device only inside the block (lean mode) and returns it to the CPU
  afterwards, releasing its cached device memory.
- :func:`chunk_feed_forward` runs the UNet's transformer feed-forward layers one frame at a time (lean mode): the
  GEGLU's 8x-wide hidden tensor then exists for one frame instead of the whole window.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from diffusers.models.attention import BasicTransformerBlock, TemporalBasicTransformerBlock
from diffusers.models.attention_processor import Attention, AttnProcessor2_0

__all__ = ["chunk_feed_forward", "resident", "use_sdpa_attention"]


def use_sdpa_attention(*modules: torch.nn.Module) -> int:
    """``AttnProcessor2_0`` on every diffusers ``Attention`` inside ``modules``; returns how many were set."""
    n = 0
    for module in modules:
        for m in module.modules():
            if isinstance(m, Attention) and not isinstance(m.processor, AttnProcessor2_0):
                m.set_processor(AttnProcessor2_0())
            n += isinstance(m, Attention)
    return n


@contextmanager
def resident(module: torch.nn.Module, device: torch.device, enabled: bool):
    """With ``enabled`` and a CUDA ``device``: ``module`` on ``device`` inside the block, on the CPU after it."""
    if not enabled or device.type != "cuda":
        yield module
        return
    module.to(device)
    try:
        yield module
    finally:
        module.to("cpu")
        torch.cuda.empty_cache()


def chunk_feed_forward(unet: torch.nn.Module, enabled: bool) -> None:
    """Feed-forward of every transformer block one frame per chunk (``enabled``) or in one piece."""
    for m in unet.modules():
        if isinstance(m, TemporalBasicTransformerBlock):  # hidden [B*h*w, T, C]: chunks along T (diffusers' dim 1)
            m.set_chunk_feed_forward(1 if enabled else None)
        elif isinstance(m, BasicTransformerBlock):  # spatial, hidden [B*T, h*w, C]: chunks along frames
            m.set_chunk_feed_forward(1 if enabled else None, dim=0)
