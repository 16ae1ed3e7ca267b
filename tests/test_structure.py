"""The package's shape, checked against its source (issue 19, points 1, 3, 4 and 11).

The rules are the ones docs/architecture.md draws:

- imports point one way (no cycle), and no private name crosses a module;
- layering: a package imports only from the layers below it (LAYERS);
- a model kind is one file: no model-kind string outside ``eyetohand/models`` (the kinds are read
  from the model registry, so a new model is covered without editing this file);
- imports sit at the top of their module, except the heavy or optional ones listed in LAZY, which
  ``import eyetohand`` and the command line's parser must not pay for;
- ``import eyetohand`` loads none of cv2, scipy, matplotlib, SQLAlchemy, FastAPI, uvicorn;
- no function over FUNCTION_LINES lines and no module over MODULE_LINES lines without a stated
  reason: a comment starting with ``# Long:`` in the function's first lines (or the module's).
"""

from __future__ import annotations

import ast
import os
import pathlib
from pathlib import Path
import subprocess
import sys

import pytest

from eyetohand.models import MODELS
from eyetohand.models import CORRECTION_SUFFIX

ROOT = pathlib.Path(__file__).resolve().parents[1] / "src" / "eyetohand"

PKG = ROOT


def _module_paths() -> dict[str, Path]:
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
    modules = _module_paths()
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
    modules = _module_paths()
    bad = []
    for name, path in modules.items():
        for mod, names in _imports(name, path, modules):
            for n in names:
                if n.startswith("_") and not n.startswith("__") and mod != name:
                    bad.append(f"{name} imports {mod}.{n}")
    assert bad == []


# Each layer may import from the layers before it, never from its own row's siblings or later rows.
LAYERS: list[set[str]] = [
    {"version", "core"},
    {"data"},
    {"models"},
    {"optimize"},
    {"fitting"},
    {"calibration", "simulate"},
    {"plotting", "exchange", "imaging"},
    {"analysis"},
    {"registry"},
    {"service"},
    {"cli"},
    {"__main__"},
]

# Words that are a model kind and also something else: where these files use them, they mean the other
# thing (the PSO preset named after the paper, the `paper` command and its HTTP route).
OTHER_MEANING = {
    "paper": {"optimize/pso.py", "analysis/paper/compute.py", "cli/__init__.py", "cli/paper_cmd.py",
              "service/routes/paper.py"},
}

# The only modules a function may import inside its body: heavy third-party libraries, and the
# package's own modules that load them at their top (so `import eyetohand` and `eyetohand --help`
# stay light). Every other import is at the top of its module.
LAZY = {
    "cv2", "scipy", "matplotlib", "sqlalchemy", "fastapi", "starlette", "uvicorn", "uvloop",
    "tqdm", "PIL", "platformdirs", "psycopg", "psycopg2", "httpx",
    "eyetohand.imaging.detect", "eyetohand.imaging.pairing", "eyetohand.imaging",
    "eyetohand.registry", "eyetohand.service", "eyetohand.plotting",
}

HEAVY = ("cv2", "scipy", "matplotlib", "sqlalchemy", "fastapi", "uvicorn", "starlette")

FUNCTION_LINES = 80
MODULE_LINES = 600
REASON = "# Long:"


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        parts = list(rel.with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        name = ".".join(["eyetohand", *parts])
        yield path, rel, name, ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


MODULES = list(_modules())


def _absolute(node: ast.ImportFrom | ast.Import, name: str, path: pathlib.Path) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if not node.level:
        return [node.module or ""]
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    target = ".".join(base + ([node.module] if node.module else []))
    if node.module:
        return [target]
    return [f"{target}.{alias.name}" for alias in node.names]


def _layer(top: str) -> int:
    for i, row in enumerate(LAYERS):
        if top in row:
            return i
    raise AssertionError(f"package eyetohand.{top} is in no layer of LAYERS (add it, and to docs/architecture.md)")


def _top(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_package_has_a_layer():
    for _, _, name, _ in MODULES:
        if name != "eyetohand":
            _layer(_top(name))


def test_imports_go_down_the_layers_only():
    wrong = []
    for path, rel, name, tree in MODULES:
        if name == "eyetohand":      # the package's front door re-exports from below
            continue
        here = _layer(_top(name))
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for target in _absolute(node, name, path):
                if not target.startswith("eyetohand.") or _top(target) == _top(name):
                    continue
                there = _layer(_top(target))
                if there >= here:
                    wrong.append(f"{rel}:{node.lineno} imports {target} (layer {there} from layer {here})")
    assert not wrong, "\n".join(wrong)


def _kinds() -> set[str]:
    return set(MODELS) | {kind + CORRECTION_SUFFIX for kind in MODELS}


def test_no_model_kind_literal_outside_models():
    kinds = _kinds()
    assert {"homography", "affine", "paper"} <= kinds      # the registry is what the test reads
    found = []
    for _, rel, _, tree in MODULES:
        if rel.parts[0] == "models":
            continue
        docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                      if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                      and n.body and isinstance(n.body[0], ast.Expr)
                      and isinstance(n.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and node.value in kinds and id(node) not in docstrings
                    and str(rel) not in OTHER_MEANING.get(node.value, ())):
                found.append(f"{rel}:{node.lineno} {node.value!r}")
    assert not found, "model-kind literals outside eyetohand/models:\n" + "\n".join(found)


def _lazy(target: str) -> bool:
    return any(target == m or target.startswith(m + ".") for m in LAZY)


def test_imports_inside_functions_are_only_the_listed_lazy_ones():
    found = []
    for path, rel, name, tree in MODULES:
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    for target in _absolute(node, name, path):
                        if not _lazy(target):
                            found.append(f"{rel}:{node.lineno} {fn.name}() imports {target}")
    assert not found, "imports inside functions that belong at the top:\n" + "\n".join(sorted(set(found)))


def _run(code: str) -> str:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.parametrize("statement", [
    "import eyetohand",
    "import eyetohand; eyetohand.calibrate",
    "from eyetohand.cli import build_parser; build_parser()",
])
def test_light_imports_load_no_heavy_library(statement):
    loaded = _run(f"{statement}\nimport sys\nprint(' '.join(sorted(sys.modules)))").split()
    heavy = sorted({m.split(".")[0] for m in loaded if m.split(".")[0] in HEAVY})
    assert heavy == [], f"{statement!r} loads {heavy}"


def _stated(lines: list[str], first: int, last: int) -> bool:
    return any(line.strip().startswith(REASON) for line in lines[first - 1:last])


def test_no_long_function_without_a_stated_reason():
    long = []
    for path, rel, _, tree in MODULES:
        lines = path.read_text(encoding="utf-8").splitlines()
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                size = fn.end_lineno - fn.lineno + 1
                body = fn.body[1] if len(fn.body) > 1 and isinstance(fn.body[0], ast.Expr) else fn.body[0]
                if size > FUNCTION_LINES and not _stated(lines, fn.lineno, body.lineno + 2):
                    long.append(f"{rel}:{fn.lineno} {fn.name}() {size} lines")
    assert not long, "\n".join(long)


def test_no_long_module_without_a_stated_reason():
    long = []
    for path, rel, _, tree in MODULES:
        lines = path.read_text(encoding="utf-8").splitlines()
        if len(lines) > MODULE_LINES and not _stated(lines, 1, 30):
            long.append(f"{rel} {len(lines)} lines")
    assert not long, "\n".join(long)
