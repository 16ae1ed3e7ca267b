"""The page's scripts (src/eyetohand/service/static) as files: native ES modules, one per screen or
concern, that import what they use; no plain scripts, no bundler, no package manager; small
modules and functions; served with a JavaScript MIME type, which a module script requires.

(How they behave in a browser, and that they leave no global names: tests/service/test_browser.py.)
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

STATIC = Path(__file__).resolve().parents[2] / "src" / "eyetohand" / "service" / "static"
PAGES = ("index.html", "api.html")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
#: a function may be longer when the comment right above it starts so and says why
LONG_REASON = re.compile(r"^// long: \S")

IMPORT = re.compile(r'^import \{([^}]*)\} from "([^"]+)";$', re.M)
ANY_IMPORT = re.compile(r"^\s*import\b|\bimport\s*\(", re.M)
EXPORT = re.compile(r"^export (?:async )?(?:function\*? |const |let |class )([\w$]+)", re.M)
SCRIPT = re.compile(r"<script\b([^>]*)>(.*?)</script>", re.S | re.I)


def _modules() -> dict[str, str]:
    return {p.name: p.read_text(encoding="utf-8") for p in sorted(STATIC.glob("*.js"))}


def _entries() -> list[str]:
    """The modules the pages load, after checking that every script tag loads one."""
    entries = []
    for page in PAGES:
        for attrs, body in SCRIPT.findall((STATIC / page).read_text(encoding="utf-8")):
            assert re.search(r'\btype="module"', attrs), f"{page}: <script{attrs}> is not a module"
            assert body.strip() == "", f"{page}: an inline script (the CSP forbids it)"
            src = re.search(r'\bsrc="/static/([\w.-]+\.js)"', attrs)
            assert src, f"{page}: <script{attrs}> loads no file of /static"
            entries.append(src.group(1))
    return entries


def _imports(source: str) -> list[tuple[list[str], str]]:
    return [([n.strip() for n in names.split(",") if n.strip()], target) for names, target in IMPORT.findall(source)]


def test_the_pages_load_modules_that_reach_every_script():
    mods = _modules()
    entries = _entries()
    assert entries == ["main.js", "api.js"]
    seen, todo = set(), list(entries)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        todo += [target[2:] for _, target in _imports(mods[name])]
    assert seen == set(mods), f"scripts no page loads: {sorted(set(mods) - seen)}"


@pytest.mark.parametrize("name", sorted(_modules()))
def test_a_module_imports_by_name_from_files_that_export_it(name):
    mods = _modules()
    src = mods[name]
    # every import is a static `import { ... } from "./file.js"`: no bare package name (npm), no URL
    assert len(ANY_IMPORT.findall(src)) == len(IMPORT.findall(src)), f"{name}: an import not of the form import {{ a }} from \"./x.js\""
    for names, target in _imports(src):
        assert re.fullmatch(r"\./[\w-]+\.js", target), f"{name}: import from {target!r} (only the page's own files)"
        assert target[2:] in mods, f"{name}: {target} does not exist"
        exported = set(EXPORT.findall(mods[target[2:]]))
        missing = [n for n in names if n not in exported]
        assert not missing, f"{name}: {target} exports no {missing}"
        body = IMPORT.sub("", src)
        unused = [n for n in names if not re.search(rf"(?<![\w$.]){re.escape(n)}(?![\w$])", body)]
        assert not unused, f"{name}: imports {unused} from {target} and does not use them"
    assert IMPORT.search(src) or EXPORT.search(src), f"{name}: neither imports nor exports (a plain script?)"
    # nothing shared through the global object or declared for another script to find
    assert not re.search(r"\b(?:window|globalThis|self)\.[\w$]+\s*=(?!=)", src), f"{name}: assigns a global"
    assert '"use strict"' not in src, f"{name}: a module is strict already"


def _functions(source: str):
    """(name, first line, number of lines, the comment line above) of each top-level function,
    arrow function or object whose body spans lines: from its line at column 0 to the next line
    that starts with '}'."""
    lines = source.split("\n")
    for i, line in enumerate(lines):
        m = re.match(r"(?:export )?(?:async )?(?:function\*? ([\w$]+)|(?:const|let) ([\w$]+) = .*[({[]$)", line)
        if not m or not line.rstrip().endswith(("{", "(", "[")):
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith(("}", ")", "]")))
        yield m.group(1) or m.group(2), i + 1, end - i + 1, lines[i - 1] if i else ""


@pytest.mark.parametrize("name", sorted(_modules()))
def test_modules_and_functions_are_small(name):
    src = _modules()[name]
    n = src.count("\n")
    assert n <= MAX_MODULE_LINES, f"{name}: {n} lines (at most {MAX_MODULE_LINES})"
    funcs = list(_functions(src))
    long = [f"{fn} (line {at}, {length} lines)" for fn, at, length, above in funcs
            if length > MAX_FUNCTION_LINES and not LONG_REASON.match(above)]
    assert not long, f"{name}: functions over {MAX_FUNCTION_LINES} lines with no stated reason: {long}"


def test_the_function_measure_sees_a_long_function():
    body = "\n".join(f"  x += {i};" for i in range(90))
    src = f"// helper\nexport async function big(x) {{\n{body}\n}}\n// long: a table of 90 cases\nfunction ok() {{\n{body}\n}}\n"
    assert [(f, n) for f, _, n, _ in _functions(src)] == [("big", 92), ("ok", 92)]
    assert [f for f, _, n, above in _functions(src) if n > MAX_FUNCTION_LINES and not LONG_REASON.match(above)] == ["big"]


def test_no_build_step_or_package_manager():
    assert not list(STATIC.glob("package*.json")) and not (STATIC / "node_modules").exists()
    assert {p.suffix for p in STATIC.iterdir()} <= {".js", ".html", ".css"}


def test_the_service_serves_the_modules_as_javascript(tmp_path):
    from fastapi.testclient import TestClient
    from eyetohand.service import create_app
    with TestClient(create_app(tmp_path), base_url="http://127.0.0.1:8000") as client:     # a Host the service accepts
        for name in _modules():
            r = client.get(f"/static/{name}")
            assert r.status_code == 200, name
            assert r.headers["content-type"].split(";")[0] in ("text/javascript", "application/javascript"), name
            assert r.text == (STATIC / name).read_text(encoding="utf-8")          # served as it is
