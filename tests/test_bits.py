"""What a run's last bits depend on (docs/design.md §10): the record the reference cache keys its entries with."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _record(first: str) -> tuple[dict, bool]:
    """``platform_bits()`` in a fresh interpreter after running ``first``, and whether SciPy's linalg got imported."""
    code = (f"{first}\nimport json, sys\nfrom darc_cli.bits import platform_bits\n"
            "print(json.dumps([platform_bits(), 'scipy.linalg' in sys.modules]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    record, imported = json.loads(done.stdout)
    return record, imported


@pytest.mark.process
def test_the_record_is_the_same_whether_scipy_was_imported_before_or_not():
    """The cache key's BLAS list names SciPy's OpenBLAS whether SciPy's linalg is already loaded or not (a
    campaign worker has it, a fresh `darc simulate` on a warm cache does not), and it is learned without the
    import where SciPy's wheel ships its OpenBLAS."""
    before, _ = _record("import scipy.linalg")
    fresh, imported = _record("")
    assert fresh == before
    wheel = next((Path(p) / "scipy.libs" for p in sys.path if (Path(p) / "scipy.libs").is_dir()), None)
    if wheel is not None and any(wheel.glob("*openblas*.so*")):
        assert not imported
