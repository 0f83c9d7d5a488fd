"""A trivial plugin law for benchmarks/controllers.py: darc's PD written as a user would, checked every step."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from darc_cli.control import ControlLaw, ControlOutput, LawContext, NoParams, Step


class TrivialPD(ControlLaw):
    """``τ = Jᵀ(KΛ e + K ė) + g(q)``, the built-in PD's law, from the run's ``[controller]`` gains."""

    name = "trivial-pd"
    summary = "the built-in PD as a plugin (benchmark)"

    def __init__(self, ctx: LawContext, params: NoParams) -> None:
        super().__init__(ctx, params)
        K = np.array(ctx.config.K)
        self.Kp, self.Kd = K * np.array(ctx.config.Lambda), K

    def compute(self, step: Step, out: ControlOutput) -> np.ndarray:
        out.F_s1[:] = self.Kp * step.e + self.Kd * step.e_dot
        return step.J.T @ out.F_s1 + pin.computeGeneralizedGravity(self.ctx.model, self.ctx.data, step.q)
