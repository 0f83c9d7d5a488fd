"""The controller gains of docs/design.md §3, one schema for every file that gives them.

A robot TOML's ``[controller]`` (the robot's defaults, :class:`RobotGains`: every gain given) and a
run config's ``[controller]`` (:class:`darc_cli.config.ControllerConfig`: a gain left out comes from
the robot) hold the same values under the same rules, checked here once: ``K``, ``Λ``, ``ε`` and the
computed-torque gains diagonal positive definite, ``δ_d`` and ``k_e`` non-negative.
"""

from __future__ import annotations

from pydantic import Field, field_validator

from darc_cli.schema import Num, StrictModel, Vec6

__all__ = ["GAIN_NAMES", "Gains", "RobotGains"]

#: the six-vector gains, in the order the files list them
GAIN_NAMES = ("K", "Lambda", "epsilon", "delta_d", "ct_Kp", "ct_Kd")


class Gains(StrictModel):
    """Task-space gains (docs/design.md §3). Units: translation rows N·s/m and 1/s, rotation rows N·m·s/rad.

    Every gain may be left out (None): what a run config leaves out, the robot's defaults fill in.
    """

    K: Vec6 | None = Field(None, description="feedback gain on s (Eq. 3), also PD's K_d")
    Lambda: Vec6 | None = Field(None, description="s = ė + Λe; PD's K_p = KΛ")
    k_e: Num | None = Field(None, ge=0.0, description="nonlinear feedback k_e‖e‖²s")
    epsilon: Vec6 | None = Field(None, description="robust-term accuracy ε per axis (sum = ε of §3)")
    delta_d: Vec6 | None = Field(None, description="disturbance bound δ_d per axis (N, N·m)")
    ct_Kp: Vec6 | None = Field(None, description="computed-torque stiffness (1/s²)")
    ct_Kd: Vec6 | None = Field(None, description="computed-torque damping (1/s)")

    @field_validator("K", "Lambda", "epsilon", "ct_Kp", "ct_Kd")
    @classmethod
    def _positive_definite(cls, v: Vec6 | None) -> Vec6 | None:
        if v is not None and min(v) <= 0:
            raise ValueError(f"must be positive definite: every diagonal entry > 0 (got {list(v)})")
        return v

    @field_validator("delta_d")
    @classmethod
    def _nonnegative(cls, v: Vec6 | None) -> Vec6 | None:
        if v is not None and min(v) < 0:
            raise ValueError(f"must be ≥ 0 (got {list(v)})")
        return v


class RobotGains(Gains):
    """A robot's default gains (``robots/<name>.toml`` ``[controller]``): the same rules, every gain given
    (``k_e`` defaults to 0, no nonlinear feedback)."""

    K: Vec6 = Field(description="feedback gain on s (Eq. 3), also PD's K_d")
    Lambda: Vec6 = Field(description="s = ė + Λe; PD's K_p = KΛ")
    k_e: Num = Field(0.0, ge=0.0, description="nonlinear feedback k_e‖e‖²s")
    epsilon: Vec6 = Field(description="robust-term accuracy ε per axis (sum = ε of §3)")
    delta_d: Vec6 = Field(description="disturbance bound δ_d per axis (N, N·m)")
    ct_Kp: Vec6 = Field(description="computed-torque stiffness (1/s²)")
    ct_Kd: Vec6 = Field(description="computed-torque damping (1/s)")
