"""The golden tool (tests/data/golden/make_golden.py) as a module, and running it in a fresh process."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

SCRIPT = Path(__file__).resolve().parent / "data" / "golden" / "make_golden.py"


def _load_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_golden", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


golden = _load_script()
GOLDEN: dict[str, Any] = json.loads(golden.GOLDEN.read_text(encoding="utf-8"))


def skip_unless_golden_libraries() -> None:
    """Skip when the installed libraries that shape the numbers are not the golden's (regenerate after an upgrade)."""
    shifted = [f"{k} {GOLDEN['generated_with'].get(k)} → {v}" for k, v in golden.environment().items()
               if GOLDEN["generated_with"].get(k) != v]
    if shifted:
        pytest.skip("golden made with other library versions: " + ", ".join(shifted))


def skip_unless_golden_plant(case: str, now: dict[str, Any]) -> None:
    """Skip a case made with the compiled plant step where it did not run (the Python plant agrees to ≈ 1e-12)."""
    if GOLDEN["cases"][case]["plant_implementation"] == "native" and now["plant_implementation"] != "native":
        pytest.skip(f"golden made with the compiled plant step, which did not run here ({case}): "
                    "build darc_cli._native (pip install -e .)")


def run_script(out: Path, *, code: str | None = None, env: dict[str, str] | None = None,
               cases: tuple[str, ...] = ()) -> dict[str, Any]:
    """make_golden.py (or ``code``, given the output path as argv[1]) in a fresh process, with the default
    compiled step and the reference cache off; the document it wrote."""
    base = {k: v for k, v in os.environ.items() if k != "DARC_NATIVE"} | {"DARC_CACHE_DIR": "off"}
    command = [sys.executable, str(SCRIPT), "--out", str(out), *cases] if code is None else \
        [sys.executable, "-c", code, str(out)]
    done = subprocess.run(command, env=base | (env or {}), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, f"make_golden.py failed:\n{done.stderr[-3000:]}"
    return json.loads(out.read_text(encoding="utf-8"))


def difference(expected: Any, actual: Any, rtol: float | None, where: str = "") -> str | None:
    """:func:`make_golden.first_difference`, saying which comparison it made."""
    found = golden.first_difference(expected, actual, where, rtol)
    if found is None:
        return None
    how = "bit for bit (same platform)" if rtol is None else f"at {rtol:g} relative (golden made on another platform)"
    return f"{found} [compared {how}]"
