"""The Pinocchio truth plant under its historical name (docs/design.md §4, §9).

The plant engines live in :mod:`darc_cli.plants`; ``Plant`` here is the
Pinocchio plant (the reference implementation), kept importable from this module.
The protocol every engine implements is :class:`darc_cli.plants.protocol.Plant`.
"""

from __future__ import annotations

from darc_cli.plants.pinocchio import PinocchioPlant as Plant
from darc_cli.plants.pinocchio import Sensing, disturbance_profile, rk4_tableau, sensing, true_parameters

__all__ = ["Plant", "Sensing", "disturbance_profile", "rk4_tableau", "sensing", "true_parameters"]
