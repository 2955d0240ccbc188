"""The only Hydra-aware module in the package: instantiate groups of objects from a composed config."""

from __future__ import annotations

import logging

from hydra.utils import instantiate
from omegaconf import DictConfig

log = logging.getLogger(__name__)

__all__ = ["instantiate_group"]


def instantiate_group(cfg: DictConfig | None, kind: str) -> list:
    """Instantiate every entry with a ``_target_`` of a dict-like group (callbacks, loggers)."""
    if not cfg:
        return []
    objects = []
    for name, sub in cfg.items():
        if isinstance(sub, DictConfig) and "_target_" in sub:
            log.info("Instantiating %s <%s> (%s)", kind, sub._target_, name)
            objects.append(instantiate(sub))
    return objects
