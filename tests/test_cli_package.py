"""The layout of ``darc_cli.cli``: common ← command groups ← ``__init__``, and a light ``import``."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import darc_cli.cli

CLI = Path(darc_cli.cli.__file__).parent


def _cli_imports(path: Path) -> set[str]:
    """The ``darc_cli.cli`` modules a file imports, anywhere in it (top level or inside a function)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("darc_cli.cli"):
            names = [f"{node.module}.{a.name}" for a in node.names] if node.module == "darc_cli.cli" else [node.module]
            found |= {n for n in names if n.removeprefix("darc_cli.cli.").isidentifier()}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("darc_cli.cli")}
    return found


def test_command_modules_import_only_common() -> None:
    """Every command module imports, of the cli package, only ``darc_cli.cli.common``; common imports none."""
    for path in sorted(CLI.glob("*.py")):
        if path.name == "__init__.py":
            continue
        allowed = set() if path.stem == "common" else {"darc_cli.cli.common"}
        assert _cli_imports(path) <= allowed, (path.name, _cli_imports(path) - allowed)


@pytest.mark.process
def test_importing_the_cli_loads_no_library_module() -> None:
    """``import darc_cli.cli`` (what ``darc --help`` pays) loads neither Pinocchio nor a run reader nor a recorder."""
    heavy = ("pinocchio", "darc_cli.compare", "darc_cli.runs", "darc_cli.config", "darc_cli.robot",
             "darc_cli.recorders.rundata", "darc_cli.campaigns.spec", "darc_cli.trajectories")
    code = f"import sys, darc_cli.cli; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


@pytest.mark.process
def test_darc_help_lists_every_command_group() -> None:
    """``python -m darc_cli --help`` exits 0 and lists every command and command group."""
    out = subprocess.run([sys.executable, "-m", "darc_cli", "--help"], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    for name in ("identify", "simulate", "runs", "compare", "replay", "export", "robots", "trajectories", "campaign"):
        assert f" {name} " in out.stdout, name
