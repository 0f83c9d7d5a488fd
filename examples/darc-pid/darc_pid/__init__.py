"""darc-pid: a task-space PID controller for darc, packaged as a plugin (copy this folder to start your own).

Installed, it is the controller ``pid`` (entry point ``darc.controllers``)::

    pip install -e examples/darc-pid
    darc simulate --controller pid --scenario payload
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field, field_validator

from darc_cli.control import ControlLaw, ControlOutput, LawContext, Step

__all__ = ["TaskSpacePID"]
__version__ = "0.1.0"

#: the share of K_p Λ the default K_i takes: the integral acts an order of magnitude slower than s = ė + Λe
KI_FRACTION = 0.1
#: the default integral limit: this many times the rated payload's weight (N), times 0.1 m on the rotation rows (N·m)
LIMIT_PAYLOADS = 2.0
LEVER = 0.1
GRAVITY = 9.81

Six = tuple[float, float, float, float, float, float]


class PIDParams(BaseModel):
    """The PID's gains, diagonal, rows (x, y, z, rx, ry, rz) in the world frame."""

    model_config = ConfigDict(extra="forbid")

    Kp: Six = Field(description="stiffness: N/m (translation), N·m/rad (rotation)")
    Ki: Six = Field(description="integral gain: N/(m·s) (translation), N·m/(rad·s) (rotation); 0 turns it off")
    Kd: Six = Field(description="damping: N·s/m (translation), N·m·s/rad (rotation)")
    integral_limit: Six = Field(description="largest integral force per axis: N (translation), N·m (rotation)")

    @field_validator("Kp", "Ki", "Kd", "integral_limit")
    @classmethod
    def _nonnegative(cls, v: Six) -> Six:
        if min(v) < 0 or not np.all(np.isfinite(v)):
            raise ValueError(f"must be finite and ≥ 0 per axis (got {list(v)})")
        return v


class TaskSpacePID(ControlLaw):
    """Task-space PID with nominal gravity compensation and a clamped integrator (conditional integration)::

        F_I,k+1 = clamp(F_I,k + dt K_i e_k, −F_I,max, F_I,max)      per axis
        F_s1    = K_p e + K_d ė + F_I,k                               feedback
        F_a     = G_x(q) = J⁻ᵀ g(q)                                   nominal gravity, as darc's pd
        τ       = Jᵀ F_s1 + g(q),  F = F_a + F_s1

    Anti-windup by conditional integration: the integral force stops growing on an axis at its limit
    and integrates back at once when the error changes sign (no back-calculation gain to tune). The
    integral is kept as a force (N, N·m), so the limit is the most it may ever add.
    """

    name = "pid"
    summary = "task-space PID with a clamped integrator and nominal gravity compensation"
    Params = PIDParams

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        self.Kp, self.Ki, self.Kd = (np.array(getattr(params, k), dtype=float) for k in ("Kp", "Ki", "Kd"))
        self.limit = np.array(params.integral_limit, dtype=float)
        self.Ki_dt = self.Ki * ctx.dt
        self.integral = np.zeros(6)  # F_I, N and N·m

    @classmethod
    def defaults(cls, robot: Any) -> dict[str, Any]:
        """From the robot TOML's gains, as darc's pd: ``K_d = K``, ``K_p = KΛ``, ``K_i = 0.1 K_p Λ``."""
        gains = robot.spec.controller
        K, Lam = np.array(gains.K), np.array(gains.Lambda)
        weight = round(LIMIT_PAYLOADS * robot.spec.payload_limit * GRAVITY, 6)
        return {"Kp": (K * Lam).tolist(), "Ki": (KI_FRACTION * K * Lam * Lam).tolist(), "Kd": K.tolist(),
                "integral_limit": [weight] * 3 + [round(weight * LEVER, 6)] * 3}

    def reset(self) -> None:
        super().reset()
        self.integral[:] = 0.0

    def compute(self, step: Step, out: ControlOutput) -> None:
        np.multiply(self.Kp, out.e, out=out.F_s1)
        out.F_s1 += self.Kd * out.e_dot
        out.F_s1 += self.integral
        np.dot(step.J.T, out.F_s1, out=out.tau)
        g = pin.computeGeneralizedGravity(self.ctx.model, self.ctx.data, step.q)
        out.tau += g
        step.solve(g, out.F_a, transpose=True)  # G_x = J⁻ᵀ g, reported; τ adds g itself
        np.add(out.F_a, out.F_s1, out=out.F)
        # after the step's force: F_I,k is used at step k, as DARC uses θ̂_k
        self.integral += self.Ki_dt * out.e
        np.clip(self.integral, -self.limit, self.limit, out=self.integral)
