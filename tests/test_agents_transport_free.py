"""The control stack in agents/ is transport-free: importing every module of it loads
neither zenoh nor fmpy (checked in a fresh interpreter, so other tests' imports cannot hide it)."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import agents


def test_agents_import_neither_zenoh_nor_fmpy():
    modules = sorted(f"agents.{m.name}" for m in pkgutil.iter_modules(agents.__path__))
    assert "agents.agent" in modules and "agents.fractional" in modules
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        "bad = sorted(n for n in sys.modules if n.split('.')[0] in ('zenoh', 'fmpy'))\n"
        "print(','.join(bad))\n"
    )
    root = Path(agents.__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=root, timeout=120, check=True
    )
    assert out.stdout.strip() == "", f"agents/ pulls in: {out.stdout.strip()}"


def _imported_roots(path: Path) -> set[str]:
    import ast

    roots = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_module_of_agents_imports_zenoh_or_fmpy_anywhere():
    """Also imports inside functions (a lazy import would not show in sys.modules)."""
    files = sorted(Path(agents.__file__).parent.rglob("*.py"))
    assert len(files) > 5
    banned = {"zenoh", "fmpy"}
    offenders = {f.name: sorted(r & banned) for f in files if (r := _imported_roots(f)) & banned}
    assert offenders == {}
    # the scan sees lazy imports: the orchestrator's transport imports zenoh inside functions
    transport = Path(agents.__file__).resolve().parents[1] / "orchestrator" / "hosting" / "zenoh_base.py"
    assert "zenoh" in _imported_roots(transport)
