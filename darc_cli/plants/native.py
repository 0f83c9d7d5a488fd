"""The Pinocchio truth plant with its rigid step compiled (docs/design.md §4, §9).

Everything but :meth:`NativePinocchioPlant.step` and the plain saturation is
:class:`~darc_cli.plants.pinocchio.PinocchioPlant`'s own code: the same truth models
(handed to C++ as Pinocchio's serialization, so the same bits), wrench draw, sensors and
actuator chain. The step is the same RK4 on ``M q̈ + C q̇ + g + τ_f + Jᵀ d = τ`` with the
same friction law and the payload on or off per step (pick and place), one C++ call per
control period; tests/test_plants_native.py holds it to the Python step within 1e-12 rad.
Elastic joints have no compiled step: :func:`darc_cli.plants.build_plant` gives those to the
Python plant and the run's summary says so.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from darc_cli.config import RunConfig
from darc_cli.plants.pinocchio import PinocchioPlant
from darc_cli.robot import Robot

__all__ = ["NativePinocchioPlant"]


class NativePinocchioPlant(PinocchioPlant):
    """:class:`PinocchioPlant` whose rigid step (and plain saturation) run in ``darc_cli._native``."""

    implementation = "native"

    def __init__(self, native: ModuleType, robot: Robot, cfg: RunConfig, q0: np.ndarray,
                 v0: np.ndarray | None = None) -> None:
        super().__init__(robot, cfg, q0, v0)
        if self.elastic:
            raise ValueError("the compiled step has no elastic joints: use PinocchioPlant")
        self._ext = native
        self._models = (self.model_empty.saveToString(), self.model_loaded.saveToString())
        self._kinematics = native.Kinematics(self._models[0], self.fid)
        self.hold_window(0)
        if self.passthrough:  # with a delay or lag the actuator chain (Python) has the method
            self.saturate = self._native.saturate  # type: ignore[method-assign]

    def hold_window(self, k: int) -> int:
        """The rows of the window holding ``k``, handed to a compiled step built for them (its
        indices are the window's rows; the arrays are copied into it)."""
        i = super().hold_window(k)
        self._native = self._ext.RigidStep(
            *self._models, self.fid, self.viscous, self.coulomb, self.inv_vs, self.h, self.substeps,
            np.ascontiguousarray(self._d, dtype=float), np.ascontiguousarray(self._attached, dtype=bool),
            self.tau_max, bool(self.saturation))
        self._native_step = self._native.step
        return i

    def ee_poses(self, q: np.ndarray, p: np.ndarray, R: np.ndarray) -> None:
        """:meth:`PinocchioPlant.ee_poses` in one compiled call (the same FK of the same model, row by row)."""
        if not len(q):
            return
        q = np.ascontiguousarray(q, dtype=float)
        if _writable_in_place(p) and _writable_in_place(R):  # the loop's trace rows: written directly
            self._kinematics.poses(q, p, R)
            return
        # the extension would convert any other array into a temporary copy and the poses would be lost
        p_out, R_out = np.empty((len(q), 3)), np.empty((len(q), 3, 3))
        self._kinematics.poses(q, p_out, R_out)
        p[...], R[...] = p_out, R_out

    def step(self, k: int, tau: np.ndarray) -> None:
        """One control period in one compiled call (rows of a fresh array: earlier measurements stay untouched)."""
        i = k - self._w0
        if not 0 <= i < self._wn:
            i = self.hold_window(k)
        x = self._native_step(i, tau, self.q, self.v)
        self.q, self.v = x[0], x[1]


def _writable_in_place(a: np.ndarray) -> bool:
    """Whether the compiled module writes into ``a`` itself (C-contiguous float64), not into a converted copy."""
    return a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
