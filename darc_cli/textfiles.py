"""The file parsers' former home, still imported by :mod:`darc_cli.trajectories` alone.

The parsers live in :mod:`darc_cli.schema`. This module goes once the trajectories stage imports
them from there (it is being restructured separately); nothing else may import it.
"""

from __future__ import annotations

from darc_cli.schema import check_depth, parse_toml

__all__ = ["check_depth", "parse_toml"]
