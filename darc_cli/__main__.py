"""``python -m darc_cli`` and the ``darc`` console script.

The CLI's imports (Typer, Rich, NumPy: ≈ 0.3 s) happen inside the guard, so a Ctrl-C,
SIGTERM or SIGHUP while they load exits with the usual code (130, 143, 129) and one
word instead of a traceback.
"""

from __future__ import annotations

import sys


def main() -> None:
    """Console-script entry point (``darc = "darc_cli.__main__:main"``)."""
    from darc_cli import stops

    stops.install()
    try:
        from darc_cli.cli import main as cli_main
    except KeyboardInterrupt as stop:
        sys.stderr.write(f"{str(stop) or 'interrupted'}\n")
        raise SystemExit(stops.exit_code(stop)) from None
    cli_main()


if __name__ == "__main__":
    main()
