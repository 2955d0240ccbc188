"""Shared pytest setup: repo root on sys.path (so ``tests.<topic>_fixtures`` import), quiet threads."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture
def seeded():
    """Deterministic torch RNG for a test."""
    torch.manual_seed(0)
    return torch.Generator().manual_seed(0)
