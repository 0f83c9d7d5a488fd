"""darc: direct adaptive robust control experiments for 6-DOF industrial robots."""

from __future__ import annotations

from darc_cli.version import __version__

__all__ = ["__version__", "simulate"]


def simulate(config=None, **kwargs):  # type: ignore[no-untyped-def]
    """Run one experiment: see :func:`darc_cli.simulation.simulate` (imported lazily: the CLI starts fast)."""
    from darc_cli.simulation import simulate as _simulate

    return _simulate(config, **kwargs)
