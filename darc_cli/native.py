"""The compiled hot path: ``darc_cli._native``, when it was built and is enabled.

``pip install -e .`` builds it with a C++ compiler (CMakeLists.txt); without one darc installs
anyway and runs the Python plant and controllers, which stay the readable reference
(tests hold the two to 1e-12). ``DARC_NATIVE=0`` in the environment disables the extension.

The module is loaded once per process; :func:`module` returns it or ``None`` and
:func:`status` says why in one line (``darc --version`` prints it, summary.json records which
plant implementation ran).
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator
from types import ModuleType
from typing import Any

__all__ = ["ENV", "available", "kinematics", "module", "notice", "python_only", "status"]

#: ``DARC_NATIVE=0`` runs the Python plant and controllers even where the extension is built
ENV = "DARC_NATIVE"
#: the interface version of native/darc_native.cpp this code calls (a module built from older sources is refused)
INTERFACE = 7


@functools.cache
def _load() -> tuple[ModuleType | None, str]:
    if os.environ.get(ENV, "1").strip() == "0":
        return None, f"disabled ({ENV}=0)"
    import pinocchio as pin  # first: it loads the Boost.Serialization library _native uses

    try:
        from darc_cli import _native  # type: ignore[attr-defined]
    except ImportError as err:
        if "_native" in str(err) and "cannot import name" in str(err):  # no darc_cli/_native*.so
            return None, "not built (`pip install -e .` with a C++ compiler builds it)"
        return None, f"cannot be loaded ({err}); rebuild with `pip install -e .`"
    if getattr(_native, "interface", 0) != INTERFACE:
        return None, "built from older sources; rebuild with `pip install -e .`"
    if _native.pinocchio_version != pin.__version__:
        # the models cross as Pinocchio's own serialization: both sides must be one version
        return None, (f"built against Pinocchio {_native.pinocchio_version} but {pin.__version__} is installed; "
                      "rebuild with `pip install -e .`")
    return _native, f"available (Pinocchio {pin.__version__})"


_python_only = 0  # > 0 inside python_only(): plants and controllers built there use no extension


def module() -> ModuleType | None:
    """The extension module, or ``None`` when it is absent, stale or disabled."""
    return None if _python_only else _load()[0]


@contextlib.contextmanager
def python_only() -> Iterator[None]:
    """Inside, :func:`module` is ``None``: what is built there (``prepare``) is the pure-Python
    reference, to run beside the compiled one in one process (tests, benchmarks)."""
    global _python_only
    _python_only += 1
    try:
        yield
    finally:
        _python_only -= 1


def kinematics(model: Any, frame: int) -> Any | None:
    """The compiled kinematics of ``model`` (a ``pin.Model``) at frame ``frame``, or ``None`` without the module:
    batch poses and pose errors for the measured EE pose and the metrics (one call per block of rows)."""
    ext = module()
    return None if ext is None else ext.Kinematics(model.saveToString(), int(frame))


def available() -> bool:
    return _load()[0] is not None


def status() -> str:
    """One line: ``native plant step: available (...)`` or why not."""
    return f"native plant step: {_load()[1]}"


def notice() -> str | None:
    """The one-line notice for a run that falls back because the extension is missing or stale
    (none when it is available or disabled on purpose)."""
    mod, why = _load()
    if mod is not None or why.startswith("disabled"):
        return None
    return f"notice: running the Python plant: the native plant step is {why}"
