"""The package's layout stays as the README's map draws it: every module in the map, none
over ~600 lines, and no import circle between modules (at any level, lazy imports in
functions included)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "l2g"
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, known: dict[str, Path]) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("l2g"):
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("l2g")}
    return {m for m in found if m in known}


def test_no_module_is_over_600_lines() -> None:
    sizes = {p.relative_to(ROOT): len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    assert {p: n for p, n in sizes.items() if n > MAX_LINES} == {}


def test_no_import_circle() -> None:
    modules = _modules()
    graph = {m: _imports(p, modules) for m, p in modules.items()}

    def inside(a: str, b: str) -> bool:  # a package and its own module: not a circle
        return a.startswith(b + ".") or b.startswith(a + ".")

    circles = []
    for start in graph:
        stack, seen = [(start, [start])], {start}
        while stack:
            node, path = stack.pop()
            for dep in graph[node]:
                if dep == start and len(path) > 1 and not any(inside(start, m) for m in path):
                    circles.append(path + [start])
                elif dep not in seen and not inside(dep, start):
                    seen.add(dep)
                    stack.append((dep, path + [dep]))
    assert circles == []


def test_the_readme_map_names_every_module() -> None:
    readme = (ROOT / "README.md").read_text()
    missing = [
        str(p.relative_to(PACKAGE))
        for p in PACKAGE.rglob("*.py")
        if p.name != "__init__.py" and p.parent == PACKAGE and p.name not in readme
    ]
    assert missing == []
