"""The plant protocol: what :func:`darc_cli.loop.run_loop` asks of a simulated robot (docs/design.md §9).

Any object with these members can be driven by the loop, scored by
:func:`darc_cli.metrics.compute_metrics` and recorded: the Pinocchio plant (the
reference: exact rigid-body RK4 and every truth feature), the MuJoCo plant, or a
user's own. The controller never sees it (docs/design.md §5).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from darc_cli.robot import Robot

__all__ = ["Plant"]


@runtime_checkable
class Plant(Protocol):
    """A simulated robot stepped at the control rate with a zero-order-hold torque.

    State: ``q, v`` are the true (link-side) joint positions and velocities at the
    current control step; ``step`` rebinds them to fresh arrays, so arrays handed
    out earlier (by ``measure`` too) are never modified later.
    """

    #: the robot whose joint limits the loop checks (``robot.q_min``, ``robot.q_max``)
    robot: Robot
    q: np.ndarray
    v: np.ndarray
    #: (steps, 6) the EE wrench ``d`` of Eq. 1 held over each control period (world frame, N and N·m)
    d: np.ndarray
    #: ``measure`` returns the state itself and ``ee_pose`` the controller's own forward kinematics of it
    ideal_sensing: bool
    #: ``saturate`` returns its argument whenever it reports no saturation (then the loop stores τ in bulk)
    passthrough: bool

    def measure(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders and the velocity estimate report at step ``k``: ``(q_meas, v_meas)``."""
        ...

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """The actuators: ``(torque applied over the coming period, whether a limit clipped the command)``."""
        ...

    def step(self, k: int, tau: np.ndarray) -> None:
        """Advance one control period with ``tau`` (what ``saturate`` returned) held and ``d[k]`` applied."""
        ...

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The true EE position (3,) and rotation (3, 3) at the current state.

        Optional beside it: ``ee_poses(q, p, R)``, the pose of every row of true positions ``q`` (n, 6)
        written into ``p`` (n, 3) and ``R`` (n, 3, 3), for a plant whose pose depends on ``q`` alone;
        with it the loop fills a block's poses at once instead of calling ``ee_pose`` each step. Likewise
        ``readings_in_bulk`` (true) with ``measured_rows(k0, q, v, q_out, v_out)``: the readings ``measure``
        gave at steps ``k0, k0 + 1, …`` of true rows ``q, v``, for sensors whose reading of a step depends
        on that step's rows alone; the loop then stores them a block at a time."""
        ...

    def reset(self) -> None:
        """Back to the initial state: ``q(0), v(0)`` and every internal memory (queues, filters)."""
        ...
