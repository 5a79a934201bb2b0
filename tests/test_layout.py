"""The layout rules of docs/architecture.md, checked on the source: module and function sizes, no
private name used across modules, and function-level imports only for heavy optional dependencies,
each with its reason on the line. (The dependency direction between the role packages and the
absence of import cycles are checked by import-linter: `lint-imports`, configured in pyproject.toml.)"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("orchestrator", "agents", "fmus")
PROJECT_ROOTS = {*PACKAGES, "tests"}
MAX_MODULE_LINES = 900
MAX_FUNCTION_LINES = 120
SOURCES = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _id(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def test_the_scan_sees_every_role_package():
    names = {_id(p) for p in SOURCES}
    for module in (
        "orchestrator/cli.py",
        "orchestrator/fmi/plant.py",
        "orchestrator/hosting/host.py",
        "orchestrator/runtime/master.py",
        "orchestrator/analysis/report.py",
        "agents/agent.py",
    ):
        assert module in names


@pytest.mark.parametrize("path", SOURCES, ids=_id)
def test_module_and_function_sizes(path: Path):
    lines = path.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_MODULE_LINES, f"{_id(path)} has {lines} lines (at most {MAX_MODULE_LINES})"
    long = [
        f"{node.name} (line {node.lineno}): {node.end_lineno - node.lineno + 1} lines"
        for node in ast.walk(_tree(path))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert long == [], f"{_id(path)}: functions over {MAX_FUNCTION_LINES} lines: {long}"


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_uses(tree: ast.Module) -> list[str]:
    """`from project.module import _name`, and `alias._name` where alias is a project module or a
    name imported from one."""
    found, imported = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PROJECT_ROOTS:
            for a in node.names:
                if _private(a.name):
                    found.append(f"line {node.lineno}: from {node.module} import {a.name}")
                imported.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PROJECT_ROOTS:
                    imported.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in imported:
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_the_private_name_scan_can_fail():
    tree = ast.parse("from orchestrator.fmi import plant\nfrom agents.messages import _X\nplant._open()\n")
    assert len(private_uses(tree)) == 2


@pytest.mark.parametrize("path", SOURCES, ids=_id)
def test_no_private_name_is_used_across_modules(path: Path):
    assert private_uses(_tree(path)) == []


def function_level_imports(path: Path) -> list[str]:
    """Imports inside functions that are not allowed: any of the project's own modules, and any
    library import without a `# reason` comment on its line."""
    source = path.read_text(encoding="utf-8").splitlines()
    bad = []
    for fn in ast.walk(_tree(path)):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for node in ast.walk(fn):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or "."]
            text = f"line {node.lineno}: {ast.unparse(node)}"
            if any(n.split(".")[0] in PROJECT_ROOTS or n == "." for n in names):
                bad.append(f"{text} (a project module: import it at the top)")
            elif "#" not in source[node.lineno - 1]:
                bad.append(f"{text} (no reason on the line)")
    return bad


@pytest.mark.parametrize("path", SOURCES, ids=_id)
def test_function_level_imports_are_heavy_dependencies_with_a_reason(path: Path):
    assert function_level_imports(path) == []


def test_help_imports_no_verb_module():
    code = (
        "import sys, contextlib, io\n"
        "from orchestrator import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    cli.main(['--help'])\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('orchestrator', 'agents', 'fmus',"
        " 'numpy', 'fmpy', 'zenoh', 'matplotlib')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert eval(out.stdout) == ["orchestrator", "orchestrator.cli"]
