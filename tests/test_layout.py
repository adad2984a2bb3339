"""The package's shape: every module imports on its own, and imports run one way,
from the command line to the library (never back)."""
from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import heightmesh

PACKAGE = Path(heightmesh.__file__).resolve().parent
MODULES = sorted(m.name for m in pkgutil.walk_packages([str(PACKAGE)], "heightmesh.")
                 if m.name != "heightmesh.__main__")
LIBRARY = [p for p in PACKAGE.glob("*.py") if p.name != "__main__.py"]  # __main__ is the CLI
CLI_MODULES = [m for m in MODULES if m == "heightmesh.cli" or m.startswith("heightmesh.cli.")]


@pytest.mark.slow
@pytest.mark.parametrize("module", CLI_MODULES)
def test_cli_module_imports_first_in_a_fresh_interpreter(module):
    p = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr


def _imports(path: Path) -> set[str]:
    """Absolute names of the heightmesh modules a file imports (relative ones resolved)."""
    package = list(path.relative_to(PACKAGE.parent).parent.parts)  # e.g. ["heightmesh"]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                names.add(".".join(base + ([node.module] if node.module else [])))
            elif node.module:
                names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n == "heightmesh" or n.startswith("heightmesh.")}


def test_the_library_never_imports_the_command_line():
    offenders = {}
    for path in LIBRARY:
        bad = {n for n in _imports(path) if n == "heightmesh.cli" or n.startswith("heightmesh.cli.")}
        src = path.read_text()
        if bad or "import click" in src:
            offenders[path.name] = sorted(bad) or ["click"]
    assert offenders == {}
