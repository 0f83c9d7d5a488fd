"""darc's own controllers (docs/design.md §3): ``darc``, ``nonlinear``, ``pd``, ``computed-torque``.

Each is a :class:`~darc_cli.control.interface.ControlLaw`; their gains are the ``[controller]``
table's (``K``, ``Lambda``, …, from the robot TOML unless given).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli.control.interface import ControlLaw, ControlOutput, LawContext, Step
from darc_cli.control.robust import robust_gains
from darc_cli.reference import ReferenceBlock

__all__ = ["DARC", "PD", "ComputedTorque", "Nonlinear", "adaptation_box"]


def adaptation_box(law: ControlLaw, config: Any, gamma: Any = None) -> None:
    """θ of the context's adapted set on ``law``: names, bounds, ``θ̂(0)`` and ``Γ dt`` from ``[controller]``."""
    ctx = law.ctx
    law.theta_names = ctx.parameter_names
    law.theta_min = np.array(config.theta_min, dtype=float)
    law.theta_max = np.array(config.theta_max, dtype=float)
    law.theta0 = np.array(config.theta_nominal, dtype=float)
    law.gamma_dt = np.array(config.gamma if gamma is None else gamma, dtype=float) * ctx.dt  # type: ignore[attr-defined]
    law.adapting = bool(np.any(law.gamma_dt > 0))  # type: ignore[attr-defined]


class DARC(ControlLaw):
    """Direct adaptive robust control (docs/design.md §3, Eqs. 4–9)::

        F    = F_a + F_s1 + F_s2
        F_a  = F_nom,d + Y_d θ̂                  from the desired trajectory only
        F_s1 = K s + k_e ‖e‖² s
        F_s2 = diag(h²/4ε) s                     per-axis robust term, see robust_gains()
        θ̂̇   = Proj_θ̂(Γ Y_dᵀ s)                  discontinuous projection
        τ    = J(q)ᵀ F

    Discrete time: F at step k uses θ̂_k, then θ̂_{k+1} = clamp(θ̂_k + dt Γ Y_d,kᵀ s_k, θ_min, θ_max):
    for a component at a bound the clamp is exactly the projection, so θ̂ never leaves the bounds.
    """

    name = "darc"
    summary = "direct adaptive robust control: model compensation on the desired trajectory, projection"
    gains = ("K", "Lambda", "k_e", "epsilon", "delta_d", "gamma", "theta_min", "theta_max", "theta_nominal")
    checked = False
    #: Γ = 0 (the ``nonlinear`` controller) where a subclass says so
    fixed_model = False

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        c = ctx.config
        adaptation_box(self, c, gamma=[0.0] * len(c.gamma or ()) if self.fixed_model else None)
        self.K = np.array(c.K)
        self.k_e = float(c.k_e)
        self._delta_d, self._epsilon = np.array(c.delta_d), np.array(c.epsilon)

    def use_block(self, block: ReferenceBlock) -> None:
        rows = block.rows
        self.Y_d, self.F_nom_d = rows.Y_d, rows.F_nom_d  # shared, read-only: no per-controller copy
        # per block: each row's gain depends on that row alone (tests/test_window.py: the same bits)
        self.k_s2, _ = robust_gains(rows.Y_d, self.theta_min, self.theta_max, self._delta_d, self._epsilon)

    def compute(self, step: Step, out: ControlOutput) -> None:
        i = step.i
        s, e = out.s, out.e
        Y = self.Y_d[i]
        np.dot(Y, self.theta_hat, out=out.F_a)
        out.F_a += self.F_nom_d[i]
        np.multiply(self.K + self.k_e * np.dot(e, e), s, out=out.F_s1)
        np.multiply(self.k_s2[i], s, out=out.F_s2)
        np.add(out.F_a, out.F_s1, out=out.F)
        out.F += out.F_s2
        np.dot(out.F, step.J, out=out.tau)  # Jᵀ F
        if self.adapting:
            theta = self.theta_hat + self.gamma_dt * np.dot(s, Y)  # Y_dᵀ s
            # clamp = projection: np.minimum/np.maximum, as np.clip costs 3× more on 22 numbers
            np.minimum(np.maximum(theta, self.theta_min, out=theta), self.theta_max, out=self.theta_hat)


class Nonlinear(DARC):
    """DARC with ``Γ = 0``: the same model compensation and robust feedback, ``θ̂ ≡ θ̂(0)`` (docs/design.md §3)."""

    name = "nonlinear"
    summary = "DARC's compensation and robust feedback with a fixed model (Γ = 0)"
    gains = ("K", "Lambda", "k_e", "epsilon", "delta_d", "theta_min", "theta_max", "theta_nominal")
    fixed_model = True


class PD(ControlLaw):
    """``F = K_p e + K_d ė (+ G_x(q))`` with ``K_p = KΛ``, ``K_d = K`` (docs/design.md §3).

    ``τ = Jᵀ(K_p e + K_d ė) + g(q)``: ``Jᵀ G_x = Jᵀ J⁻ᵀ g = g``, so gravity compensation is added in
    joint space, exactly and without a solve. ``F_a`` reports ``G_x``; ``F_s1`` the PD force.
    """

    name = "pd"
    summary = "task-space PD with nominal gravity compensation"
    gains = ("K", "Lambda", "gravity_compensation")
    checked = False

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        c = ctx.config
        K = np.array(c.K)
        self.Kp = K * np.array(c.Lambda)
        self.Kd = K
        self.gravity = bool(c.gravity_compensation)

    def compute(self, step: Step, out: ControlOutput) -> None:
        out.F_s1[:] = self.Kp * out.e + self.Kd * out.e_dot
        np.dot(step.J.T, out.F_s1, out=out.tau)
        if self.gravity:
            g = pin.computeGeneralizedGravity(self.ctx.model, self.ctx.data, step.q)
            out.tau += g
            step.solve(g, out.F_a, transpose=True)  # G_x = J⁻ᵀ g
        out.F[:] = out.F_a + out.F_s1


class ComputedTorque(ControlLaw):
    """Feedback linearization on the measured state with the nominal model (docs/design.md §3)::

        τ = M(q) J⁻¹(ẍ_d + K_d ė + K_p e − J̇ q̇) + C(q, q̇) q̇ + g(q)  =  rnea(q, q̇, q̈*)

    ``F = J⁻ᵀ τ`` is reported as ``F_a`` (it is all model-based). Its gains are ``ct_Kp``, ``ct_Kd``
    (1/s², 1/s): after feedback linearization the error obeys ``ë + K_d ė + K_p e = 0``. The robot
    defaults ``K_p = Λ²``, ``K_d = 2Λ`` put a double pole at ``−Λ``, the bandwidth of ``s = ė + Λe``.
    """

    name = "computed-torque"
    summary = "feedback linearization of the nominal model on the measured state"
    gains = ("ct_Kp", "ct_Kd", "Lambda")
    checked = False

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        self.Kp = np.array(ctx.config.ct_Kp)
        self.Kd = np.array(ctx.config.ct_Kd)
        self._a = np.zeros(ctx.model.nv)

    def use_block(self, block: ReferenceBlock) -> None:
        self._mid = hold_mean(block)

    def compute(self, step: Step, out: ControlOutput) -> None:
        jdqd = step.jdot_qdot()
        x_ddot = self._mid[step.i] + self.Kd * out.e_dot + self.Kp * out.e - jdqd
        a = step.solve(x_ddot, self._a)
        out.tau[:] = pin.rnea(self.ctx.model, self.ctx.data, step.q, step.v, a)
        step.solve(out.tau, out.F, transpose=True)
        out.F_a[:] = out.F


def hold_mean(block: ReferenceBlock) -> np.ndarray:
    """``ẍ_d`` averaged over each step's hold interval ``[t_k, t_k+dt)``, the block's rows.

    The torque is held over the interval, as ``Y_d`` and ``F_nom,d`` are taken at its midpoint
    (``reference.model_terms``); the block's last row takes the next block's first (the row itself
    at the run's end).
    """
    a = block.rows.xd_ddot
    return 0.5 * (a + np.vstack((a[1:], block.xd_ddot_next[None])))  # type: ignore[no-any-return]
