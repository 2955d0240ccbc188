"""Scale-out helpers that configs cannot express directly (class objects for FSDP wrapping)."""

from __future__ import annotations

import importlib

from lightning.pytorch.strategies import FSDPStrategy

__all__ = ["fsdp_strategy", "import_class"]


def import_class(path: str) -> type:
    """``"package.module.Class"`` -> the class; ``ValueError`` naming the path otherwise."""
    module, _, name = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"trainer.strategy.wrap_modules: cannot import {path!r} ({err})") from err


def fsdp_strategy(
    wrap_modules: list[str], sharding_strategy: str = "FULL_SHARD", activation_checkpointing: bool = False, **kwargs
) -> FSDPStrategy:
    """Lightning's FSDPStrategy with each module class in ``wrap_modules`` as one sharded unit."""
    classes = {import_class(p) for p in wrap_modules}
    return FSDPStrategy(
        auto_wrap_policy=classes,
        sharding_strategy=sharding_strategy,
        activation_checkpointing_policy=classes if activation_checkpointing else None,
        **kwargs,
    )
