"""GPU execution modes of the inference networks: SDPA attention, and residency for the memory-lean mode.

- :func:`use_sdpa_attention` sets diffusers' ``AttnProcessor2_0`` (PyTorch's ``scaled_dot_product_attention``:
  flash or memory-efficient kernels on CUDA, no ``[tokens, tokens]`` matrix in memory) on every attention layer.
- :func:`resident` keeps a network on the device only inside the block (lean mode) and returns it to the CPU
  afterwards, releasing its cached device memory.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from diffusers.models.attention_processor import Attention, AttnProcessor2_0

__all__ = ["resident", "use_sdpa_attention"]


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
