"""The adaptive and robust laws DARC descends from, in task space (docs/controllers.md, "Baselines").

All three use the ``[controller]`` gains of DARC (``K``, ``Λ``, ``Γ``, the θ bounds, and where the
law has them ``k_e``, ``ε``, ``δ_d``) on the same adapted set θ, so a comparison changes the law
only. ``e, ė, s`` are Eqs. 2–3; ``ẋ_r = ẋ_d + Λe`` and ``ẍ_r = ẍ_d + Λė`` (``s = ẋ_r − ẋ``).

* ``slotine-li`` — J.-J. E. Slotine and W. Li, "On the adaptive control of robot manipulators",
  Int. J. Robotics Research 6(3), 1987: ``F = F_nom(x, ẋ, ẋ_r, ẍ_r) + Y(x, ẋ, ẋ_r, ẍ_r) θ̂ + K s``,
  ``θ̂̇ = Γ Yᵀ s``, the regressor on the measured state, no projection.
* ``dcal`` — N. Sadegh and R. Horowitz, "Stability and robustness analysis of a class of adaptive
  controllers for robotic manipulators", Int. J. Robotics Research 9(3), 1990 (desired compensation
  adaptation law): ``F = F_nom,d + Y_d θ̂ + K s + k_e ‖e‖² s``, ``θ̂̇ = Γ Y_dᵀ s``, no projection.
* ``arc`` — B. Yao and M. Tomizuka, "Smooth robust adaptive sliding mode control of manipulators with
  guaranteed transient performance", ASME J. Dyn. Sys. Meas. Control 118(4), 1996: Slotine–Li's
  compensation on the measured state, ``F_s2 = diag(h²/4ε) s`` with ``h`` from that regressor, and
  ``θ̂̇ = Proj(Γ Yᵀ s)`` — DARC with the regressor on the measured state instead of the desired one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from darc_cli.control.builtin import adaptation_box, hold_mean
from darc_cli.control.interface import ControlLaw, ControlOutput, LawContext, Step
from darc_cli.control.measured import MeasuredTerms
from darc_cli.control.robust import robust_gains
from darc_cli.reference import ReferenceBlock

__all__ = ["ARC", "DCAL", "SlotineLi"]


class SlotineLi(ControlLaw):
    """Slotine–Li adaptive control in task space (passivity-based; docs/controllers.md)::

        F    = F_nom(x, ẋ, ẋ_r, ẍ_r) + Y(x, ẋ, ẋ_r, ẍ_r) θ̂ + K s        τ = Jᵀ F
        θ̂̇   = Γ Yᵀ s                                                  no projection

    ``F_a`` the model-based part, ``F_s1 = K s``. With ``V = ½ sᵀM_x s + ½ θ̃ᵀΓ⁻¹θ̃`` and Property 2,
    ``V̇ = −sᵀ K s`` on the exact model.
    """

    name = "slotine-li"
    summary = "Slotine–Li adaptive control: regressor on the measured state, no projection"
    gains = ("K", "Lambda", "gamma", "theta_min", "theta_max", "theta_nominal")
    checked = False
    #: clamp θ̂ to the bounds (ARC's projection)
    projection = False

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        c = ctx.config
        adaptation_box(self, c)
        self.K, self.Lambda = np.array(c.K), np.array(c.Lambda)
        self.measured = MeasuredTerms(ctx)

    def use_block(self, block: ReferenceBlock) -> None:
        self._mid = hold_mean(block)

    def reference_rates(self, step: Step) -> tuple[np.ndarray, np.ndarray]:
        """``ẋ_r = ẋ_d + Λe`` and ``ẍ_r = ẍ_d + Λė`` (``ẍ_d`` the hold-interval mean, as computed torque's)."""
        return step.xd_dot + self.Lambda * step.e, self._mid[step.i] + self.Lambda * step.e_dot

    def robust(self, Y: np.ndarray, out: ControlOutput) -> None:
        out.F_s2[:] = 0.0

    def compute(self, step: Step, out: ControlOutput) -> None:
        F_nom, Y = self.measured.terms(step, *self.reference_rates(step))
        s = out.s
        np.dot(Y, self.theta_hat, out=out.F_a)
        out.F_a += F_nom
        np.multiply(self.K, s, out=out.F_s1)
        self.robust(Y, out)
        np.add(out.F_a, out.F_s1, out=out.F)
        out.F += out.F_s2
        np.dot(out.F, step.J, out=out.tau)
        if self.adapting:
            theta = self.theta_hat + self.gamma_dt * np.dot(s, Y)
            if self.projection:
                np.minimum(np.maximum(theta, self.theta_min, out=theta), self.theta_max, out=theta)
            self.theta_hat = theta


class ARC(SlotineLi):
    """Adaptive robust control (Yao–Tomizuka) in task space, docs/controllers.md::

        F    = F_nom(x, ẋ, ẋ_r, ẍ_r) + Y θ̂ + K s + diag(h²/4ε) s,   h_i = Σ_j |Y_ij| (θ_max − θ_min)_j + δ_d,i
        θ̂̇   = Proj_θ̂(Γ Yᵀ s)                                          Eq. 9's projection

    ``Y = Y(x, ẋ, ẋ_r, ẍ_r)`` on the measured state; the robust conditions (i), (ii) of docs/design.md
    §3 hold with it as they do with ``Y_d``.
    """

    name = "arc"
    summary = "adaptive robust control: DARC's robust term and projection, regressor on the measured state"
    gains = ("K", "Lambda", "epsilon", "delta_d", "gamma", "theta_min", "theta_max", "theta_nominal")
    projection = True

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        self._delta_d, self._epsilon = np.array(ctx.config.delta_d), np.array(ctx.config.epsilon)

    def robust(self, Y: np.ndarray, out: ControlOutput) -> None:
        k_s2, _ = robust_gains(Y, self.theta_min, self.theta_max, self._delta_d, self._epsilon)
        np.multiply(k_s2, out.s, out=out.F_s2)


class DCAL(ControlLaw):
    """Sadegh–Horowitz's desired compensation adaptation law in task space (docs/controllers.md)::

        F    = F_nom,d + Y_d θ̂ + K s + k_e ‖e‖² s        τ = Jᵀ F
        θ̂̇   = Γ Y_dᵀ s                                    no projection, no robust term

    DARC without ``F_s2`` (``ε → ∞``) and without the projection: its closest ancestor.
    """

    name = "dcal"
    summary = "desired compensation adaptation law: DARC's compensation, no robust term, no projection"
    gains = ("K", "Lambda", "k_e", "gamma", "theta_min", "theta_max", "theta_nominal")
    checked = False

    def __init__(self, ctx: LawContext, params: Any) -> None:
        super().__init__(ctx, params)
        c = ctx.config
        adaptation_box(self, c)
        self.K, self.k_e = np.array(c.K), float(c.k_e)

    def use_block(self, block: ReferenceBlock) -> None:
        self.Y_d, self.F_nom_d = block.rows.Y_d, block.rows.F_nom_d

    def compute(self, step: Step, out: ControlOutput) -> None:
        i, s, e = step.i, out.s, out.e
        Y = self.Y_d[i]
        np.dot(Y, self.theta_hat, out=out.F_a)
        out.F_a += self.F_nom_d[i]
        np.multiply(self.K + self.k_e * np.dot(e, e), s, out=out.F_s1)
        np.add(out.F_a, out.F_s1, out=out.F)
        np.dot(out.F, step.J, out=out.tau)
        if self.adapting:
            self.theta_hat = self.theta_hat + self.gamma_dt * np.dot(s, Y)
