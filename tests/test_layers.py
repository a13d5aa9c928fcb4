"""The core (rodexp/*.py) sits below every plugin: it imports none of them."""

import ast
from pathlib import Path

import rodexp

CORE = Path(rodexp.__file__).resolve().parent


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.append((node.lineno, node.module))
    return out


def test_the_core_imports_no_plugin():
    files = sorted(CORE.rglob("*.py"))
    assert len(files) >= 10
    bad = [f"{p.name}:{line} imports {mod}" for p in files for line, mod in _imports(p)
           if mod == "plugins" or mod.startswith(("plugins.", "rodexp.plugins"))]
    assert bad == []
