"""The one direction of imports (docs/layout.md): a lower layer never imports a higher one."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "roverd"
# Each layer and the roverd modules it may import (its own included); anything else is upward.
ALLOWED: dict[str, tuple[str, ...]] = {
    "roverd.errors": (),
    "roverd.ports": ("roverd.errors", "roverd.core"),
    "roverd.workers": ("roverd.errors",),
    "roverd.core": ("roverd.errors", "roverd.core"),
    "roverd.adapters": ("roverd.errors", "roverd.ports", "roverd.core", "roverd.adapters"),
    "roverd.sim": ("roverd.errors", "roverd.ports", "roverd.core", "roverd.sim"),
}


def _layer(module: str) -> str | None:
    for layer in sorted(ALLOWED, key=len, reverse=True):
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every roverd module `path` imports, at any depth (function bodies and TYPE_CHECKING too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return [(line, name) for line, name in found if name.split(".")[0] == "roverd"]


MODULES = sorted(ROOT.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT.parent)))
def test_imports_point_down(path: Path) -> None:
    module = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__")
    layer = _layer(module)
    if layer is None:
        return  # roverd.app and roverd.bench sit on top: they may import everything
    upward = [
        f"{path.name}:{line} imports {name}"
        for line, name in _imports(path)
        if not any(name == ok or name.startswith(ok + ".") for ok in ALLOWED[layer])
    ]
    assert not upward, f"{layer} may import only {ALLOWED[layer]}: " + "; ".join(upward)


def test_the_layer_table_covers_the_tree() -> None:
    assert len(MODULES) > 40
    tops = {path.relative_to(ROOT).parts[0].removesuffix(".py") for path in MODULES}
    assert tops - {"__init__", "app", "bench"} == {name.split(".")[1] for name in ALLOWED}
