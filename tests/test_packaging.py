"""The install layout: every sub-package is listed in pyproject, and `gc` stays the builtin."""

from __future__ import annotations

import gc
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


def _listed_packages() -> set[str]:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return set(cfg["tool"]["setuptools"]["packages"])


def test_every_subpackage_is_listed():
    found = set()
    for init in (ROOT / "src" / "gc").rglob("__init__.py"):
        rel = init.parent.relative_to(ROOT / "src" / "gc")
        found.add(".".join(("gcrafter", *rel.parts)))
    for init in (ROOT / "data_prep").rglob("__init__.py"):
        found.add(".".join(init.parent.relative_to(ROOT).parts))
    missing = found - _listed_packages()
    assert not missing, f"add these to [tool.setuptools] packages in pyproject.toml: {sorted(missing)}"


def test_gc_is_still_the_builtin():
    assert "gc" in sys.builtin_module_names and hasattr(gc, "collect")
    import gcrafter

    assert Path(gcrafter.__file__).parent == ROOT / "src" / "gc"
