"""The package's shape: imports point one way (no cycle), no private name crosses a module."""

from __future__ import annotations

import ast
from pathlib import Path

import eyetohand

PKG = Path(eyetohand.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, list[str]]]:
    """(imported module, names taken from it) for every import in the file, functions included."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.startswith("eyetohand")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("eyetohand"):
                continue
            names = [a.name for a in node.names]
            # `from . import x` imports the submodule x
            subs = [n for n in names if f"{mod}.{n}" in modules]
            out += [(f"{mod}.{n}", []) for n in subs]
            rest = [n for n in names if n not in subs]
            if rest:
                out.append((mod, rest))
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for mod, _ in _imports(name, path, modules):
            if mod in modules and mod != name:
                graph[name].add(mod)
    return graph


def test_no_import_cycle():
    graph = _graph()
    edges = graph
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(edges[m]):
            if state.get(d) == 1:
                cycle = stack[stack.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_the_walk_sees_the_packages_imports():
    graph = _graph()
    assert "eyetohand.core.numerics" in graph["eyetohand.models.base"]
    assert "eyetohand.fitting.pipeline" in graph["eyetohand.calibration.calibrate"]
    # the numerical core imports no other module of the package
    assert graph["eyetohand.core.numerics"] == set()


def test_no_private_name_imported_across_modules():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        for mod, names in _imports(name, path, modules):
            for n in names:
                if n.startswith("_") and not n.startswith("__") and mod != name:
                    bad.append(f"{name} imports {mod}.{n}")
    assert bad == []
