"""``gcrafter`` never imports ``data_prep`` (``data_prep`` builds on ``gcrafter``, not the reverse)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "gc"


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import statement in a file, at any depth (lazy imports included)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in
              ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)):
            out.append((node.lineno, str(node.args[0].value)))
    return out


def test_gcrafter_does_not_import_data_prep():
    files = sorted(SRC.rglob("*.py"))
    assert len(files) > 20
    bad = [f"{p.relative_to(SRC.parent.parent)}:{line}: imports {mod}" for p in files
           for line, mod in _imported_modules(p) if mod == "data_prep" or mod.startswith("data_prep.")]
    assert not bad, "gcrafter must not import data_prep:\n" + "\n".join(bad)


def test_the_scan_sees_lazy_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from data_prep.build import build\n    import importlib\n"
                 "    importlib.import_module('data_prep.synthetic')\n")
    assert [m for _, m in _imported_modules(f)] == ["data_prep.build", "importlib", "data_prep.synthetic"]
