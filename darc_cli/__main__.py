"""``python -m darc_cli`` and the ``darc`` console script.

The CLI's imports (Typer, Rich, NumPy: ≈ 0.3 s) happen with stop signals deferred, so a
Ctrl-C, SIGTERM or SIGHUP while they load exits, once they are done, with the usual
code (130, 143, 129) and one line instead of a traceback (a signal raised inside a
library's import can surface as another error: numpy's ImportError).
"""

from __future__ import annotations

import os
import sys


def main() -> None:
    """Console-script entry point (``darc = "darc_cli.__main__:main"``)."""
    from darc_cli import stops
    from darc_cli.bits import one_blas_thread

    one_blas_thread(os.environ)  # before NumPy loads: here and in every process darc starts (docs/design.md §10)

    stops.defer()
    try:
        from darc_cli.cli import main as cli_main
    except BaseException:
        if stops.received is None:
            raise
    if stops.received is not None:
        sys.stderr.write(f"{stops.stopped_how(stops.received)}\n")
        raise SystemExit(128 + stops.received)
    try:
        cli_main()
    finally:  # the command is over: a signal during the interpreter's exit is noted, never a silent kill
        stops.defer()


if __name__ == "__main__":
    main()
