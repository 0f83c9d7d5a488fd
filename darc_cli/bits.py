"""What a run's last bits depend on beyond darc's code and the library versions (docs/design.md §10).

NumPy dispatches its math and reduction kernels on the CPU's SIMD features and OpenBLAS picks its
kernels per CPU core, so the same code and libraries give other last bits on another CPU. The
reference cache keys its entries with this record, and the golden fingerprints store it.
"""

from __future__ import annotations

import ctypes
import platform
from collections.abc import MutableMapping
from functools import cache
from pathlib import Path
from typing import Any

__all__ = ["blas_cores", "one_blas_thread", "platform_bits", "simd_targets"]

#: the symbol that names an OpenBLAS build's kernel set, by build (SciPy's and NumPy's wheels rename it)
_CORENAME_SYMBOLS = ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename64_",
                     "openblas_get_corename")


def one_blas_thread(env: MutableMapping[str, str]) -> None:
    """OpenBLAS on one thread in the processes started with ``env`` (NumPy reads it once, at import), unless the
    user chose a count: darc's matrices are small, and a thread per core made its one large product (the
    information matrix after a run) 15-30× slower on a busy machine and its last bits depend on the core count."""
    env.setdefault("OPENBLAS_NUM_THREADS", "1")


def simd_targets() -> dict[str, list[str]]:
    """NumPy's SIMD targets: the ``baseline`` it was built for and those its dispatch ``found`` on this CPU
    (what ``NPY_DISABLE_CPU_FEATURES`` switched off is not found)."""
    import numpy as np

    simd = np.show_config(mode="dicts").get("SIMD Extensions", {})
    return {"baseline": list(simd.get("baseline", [])), "found": list(simd.get("found", []))}


@cache
def platform_bits() -> dict[str, Any]:
    """The CPU architecture, the SIMD targets NumPy dispatches to here, and every loaded OpenBLAS's kernels."""
    import numpy as np

    _load_scipy_blas()
    np.dot(np.ones((2, 2)), np.ones((2, 2)))  # some builds load BLAS on first use
    return {"machine": platform.machine(), "numpy_simd": simd_targets(), "blas": blas_cores()}


def _load_scipy_blas() -> None:
    """Map SciPy's OpenBLAS (which the reference uses too) into this process, as ``import scipy.linalg`` does.

    A wheel's copy sits in ``scipy.libs``: loaded from there it costs ≈ 0.25 s of CPU less than the
    import, which a run on a warm reference cache would pay for this record alone. Elsewhere (a
    conda SciPy on the system's BLAS) SciPy itself loads it."""
    import importlib.util

    spec = importlib.util.find_spec("scipy")
    origin = spec.origin if spec is not None else None
    wheel_libs = sorted((Path(origin).parent.parent / "scipy.libs").glob("*openblas*.so*")) if origin else []
    try:
        for library in wheel_libs:
            ctypes.CDLL(str(library))
    except OSError:
        wheel_libs = []
    if not wheel_libs:
        import scipy.linalg  # noqa: F401


def blas_cores() -> list[str]:
    """``library: core`` for every OpenBLAS mapped into this process (empty where /proc is not there)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            libraries = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    cores = []
    for library in libraries:
        lib = ctypes.CDLL(library)
        for symbol in _CORENAME_SYMBOLS:
            function = getattr(lib, symbol, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                cores.append(f"{Path(library).name.split('-')[0]}: {function().decode()}")
                break
    return cores
