"""Masked reductions that stay finite on empty masks."""

from __future__ import annotations

import torch


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over ``mask`` (broadcast to ``values``); 0 (with gradient) when the mask is empty."""
    m = mask.expand_as(values).to(values.dtype)
    return (values * m).sum() / m.sum().clamp_min(1.0)


def prefixed(prefix: str, **terms: torch.Tensor) -> dict[str, torch.Tensor]:
    """``{f"{prefix}/{name}": value.detach()}``."""
    return {f"{prefix}/{k}": v.detach() for k, v in terms.items()}
