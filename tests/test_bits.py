"""What a run's last bits depend on (docs/design.md §10): the record the reference cache keys its entries with."""

from __future__ import annotations

import json
import os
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


_THREADS = """
import ctypes, os, sys
sys.argv = ["darc", "--version"]
from darc_cli import __main__ as entry
try:
    entry.main()
except SystemExit:
    pass
import numpy, scipy.linalg
counts = []
for line in open("/proc/self/maps"):
    if "openblas" in line.lower() and "/" in line:
        lib = ctypes.CDLL(line.split()[-1])
        for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads", "openblas_get_num_threads"):
            if hasattr(lib, name):
                counts.append(getattr(lib, name)())
                break
print("THREADS", os.environ.get("OPENBLAS_NUM_THREADS"), sorted(set(counts)))
"""


@pytest.mark.process
@pytest.mark.parametrize(("given", "expected"), [(None, "1 [1]"), ("2", "2 [2]")])
def test_the_darc_command_runs_openblas_on_one_thread_unless_the_user_chose(given, expected):
    """`darc` sets OPENBLAS_NUM_THREADS=1 before NumPy loads (its processes inherit it), so every loaded OpenBLAS
    runs on one thread and results do not depend on the number of cores; a value the user set is kept."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    done = subprocess.run([sys.executable, "-c", _THREADS], capture_output=True, text=True, cwd=ROOT, env=env,
                          check=True)
    line = next(x for x in done.stdout.splitlines() if x.startswith("THREADS"))
    assert line == f"THREADS {expected}"
