"""The package's layout stays as the README's map draws it: l2g/ in sub-packages by concern over
a small shared core, each folder importing only the folders below it (LAYERS), no import
circle between modules nor between folders (lazy imports in functions included), no module
over 600 lines, and every module in the map."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "l2g"
MAX_LINES = 600
MAX_TOP = 12  # files at the top of l2g/ besides the sub-packages, __init__.py included

# The shared core: the top-level modules every folder may import. They import only each other
# and workers/ (whose section config holds).
CORE = {"errors", "io", "paths", "grasp", "device", "distributed", "sets", "config", "params"}
# The commands' drivers at the top: `l2g-exp repro` (DVC experiments) and `l2g-exp bench`
# (figures from the stages' own code); only the CLI imports them.
DRIVERS = {"repro", "bench"}

# Which units each unit may import (besides itself). A unit is a sub-package of l2g/, "core"
# (the modules in CORE and workers/) or a driver module.
LAYERS: dict[str, set[str]] = {
    "core": set(),
    "models": {"core"},
    "data": {"core"},
    "tracking": {"core", "data"},
    "training": {"core", "models", "data", "tracking"},
    "evaluation": {"core", "models", "data", "training", "tracking"},
    "studies": {"core", "models", "data", "training", "evaluation", "tracking"},
    "report": {"core", "data", "evaluation", "tracking"},
    "pipeline": {
        "core",
        "models",
        "data",
        "training",
        "evaluation",
        "tracking",
        "studies",
        "report",
    },
}
LAYERS["repro"] = set(LAYERS["pipeline"]) | {"pipeline"}
LAYERS["bench"] = set(LAYERS["pipeline"]) | {"pipeline"}
LAYERS["cli"] = set(LAYERS["pipeline"]) | {"pipeline", "repro", "bench"}

# Folders whose modules must not load these at import time (they do inside functions): the
# report reads metrics files and draws, a data stage never needs torch.
NO_MODULE_LEVEL = {"report": ("torch",), "data": ("torch",), "tracking": ("torch",)}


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
    return {m for m in found if m in known and m != "l2g"}


def unit(module: str) -> str:
    """The layer a module belongs to: its sub-package, "core", or a driver's name."""
    parts = module.split(".")
    if len(parts) == 1:
        return "core"
    if parts[1] in DRIVERS:
        return parts[1]
    if parts[1] in CORE or parts[1] == "workers":
        return "core"
    return parts[1]


def test_every_top_level_module_has_a_layer() -> None:
    top = {p.stem for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    assert top == CORE | DRIVERS
    folders = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert folders - {"workers"} == set(LAYERS) - {"core"} - DRIVERS
    assert len(list(PACKAGE.glob("*.py"))) <= MAX_TOP


def test_each_folder_imports_only_the_folders_below_it() -> None:
    modules = _modules()
    wrong = []
    for name, path in modules.items():
        for dep in _imports(path, modules):
            if unit(dep) != unit(name) and unit(dep) not in LAYERS[unit(name)]:
                wrong.append(f"{name} -> {dep}")
    assert wrong == []


def test_no_circle_between_folders() -> None:
    """LAYERS itself is a hierarchy: following 'may import' never comes back."""
    for start in LAYERS:
        seen, todo = set(), list(LAYERS[start])
        while todo:
            u = todo.pop()
            assert u != start, f"{start} can reach itself"
            if u not in seen:
                seen.add(u)
                todo += LAYERS[u]


def test_sub_packages_say_what_they_own_and_may_import() -> None:
    for init in PACKAGE.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert len(doc) > 150 and "import" in doc, init


def test_no_torch_at_module_level_where_none_is_needed() -> None:
    modules = _modules()
    for folder, banned in NO_MODULE_LEVEL.items():
        names = sorted(m for m in modules if m.startswith(f"l2g.{folder}"))
        code = f"import sys\nfor m in {names!r}: __import__(m)\n"
        code += f"print(sorted(b for b in {banned!r} if b in sys.modules))"
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
        ).stdout.strip()
        assert out == "[]", f"importing l2g/{folder}/ loads {out}"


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


def readme_map() -> set[str]:
    """The module paths (relative to l2g/) the README's package map names: a tree whose lines
    start with a folder (`l2g/data/`, `  objects/`) or a module (`l2g/io.py`, `  render.py`),
    each indented under its folder."""
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## The package\n\n```\n", 1)[1].split("```", 1)[0]
    found, stack = set(), []  # stack: (indent, folder relative to l2g/)
    for line in block.splitlines():
        if not line.strip():
            continue
        indent, token = len(line) - len(line.lstrip()), line.split()[0]
        if indent == 0:
            if not token.startswith("l2g/"):
                continue
            stack, token = [], token[len("l2g/") :]
        while stack and stack[-1][0] >= indent:
            stack.pop()
        parent = stack[-1][1] if stack else ""
        if token.endswith("/") or token == "":
            stack.append((indent, parent + token))
        elif token.endswith(".py"):
            found.add(parent + token)
    return found


def test_the_readme_map_names_every_module() -> None:
    """Every module (data/render.py, report/tables.py, ...) under its folder in the map, and
    nothing in the map that is not a module."""
    modules = {
        p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"
    }
    named = readme_map()
    assert sorted(modules - named) == [] and sorted(named - modules) == []
