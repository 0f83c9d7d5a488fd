"""``kind = "fourier"``: a periodic joint-space excitation path, as a task-space reference (docs/design.md §8).

Each joint follows a finite Fourier series (Swevers, Ganseman, Tükel, De Schutter,
Van Brussel 1997) with fundamental ``ω = 2π / period``::

    qᵢ(t) = qᵢ₀ + Σₗ [ aᵢₗ/(ωl) sin(ωlt) − bᵢₗ/(ωl) cos(ωlt) ]
    q̇ᵢ(t) = Σₗ [ aᵢₗ cos(ωlt) + bᵢₗ sin(ωlt) ]
    q̈ᵢ(t) = Σₗ ωl [ −aᵢₗ sin(ωlt) + bᵢₗ cos(ωlt) ]


with ``qᵢ₀ = homeᵢ + Σₗ bᵢₗ/(ωl)`` so that ``q(0) = home``. The spec must start at rest:
``Σₗ aᵢₗ = 0`` (``q̇(0) = 0``) and ``Σₗ l·bᵢₗ = 0`` (``q̈(0) = 0``); being periodic, it is
home at rest again after every whole period, so ``periods`` whole periods end there
too, and the path is C∞ inside and C² at both ends.

darc's reference pipeline is task-space (docs/design.md §3: ``q_d = IK(x_d)``), so the joint
path is turned into ``x_d(t)`` by forward kinematics of the robot it was designed for,
with analytic derivatives: ``(ṗ, ω) = J(q) q̇`` and ``(p̈, ω̇) = J(q) q̈ + J̇ q̇`` (Pinocchio's
classical frame acceleration, world-aligned). Like every darc spec it is relative to
home (the package's conventions, :mod:`darc_cli.trajectories`): ``p = p0 + scale·(p_fk(q) − p_fk(home))``,
``R = R_fk(q) R_fk(home)ᵀ R0``; on the robot it was designed for, at its home pose and
scale 1, that is the forward kinematics itself, and the IK of the reference (seeded
from home, continued sample to sample) recovers the same joint path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from typing import Annotated, Literal

import numpy as np
import pinocchio as pin
from pydantic import Field, model_validator

from darc_cli.robot import load_robot
from darc_cli.trajectories.base import Samples, Trajectory
from darc_cli.trajectories.fields import MAX_COUNT, MAX_TIME, SpecBase, SpecValueError

__all__ = ["MAX_HARMONICS", "REST_TOLERANCE", "FourierSpec", "FourierTrajectory", "build_fourier",
           "fourier_joint_path", "series"]

#: "starts at rest": |q̇(0)|, |q̈(0)| below this (rad/s, rad/s²)
REST_TOLERANCE = 1e-9

#: most harmonics per joint a spec may have (`darc trajectories design` writes at most 20)
MAX_HARMONICS = 1000

Row = Annotated[list[Annotated[float, Field(strict=False)]], Field(min_length=1)]


class FourierSpec(SpecBase):
    """``kind = "fourier"``: per-joint finite Fourier series around ``home`` (see the module docstring)."""

    kind: Literal["fourier"] = "fourier"
    robot: Annotated[str, Field(min_length=1)]
    """The robot whose forward kinematics turns the joint path into the EE reference."""
    home: Annotated[list[float], Field(min_length=6, max_length=6)]
    """rad: the joint configuration the path starts and ends at (the robot's home)."""
    period: Annotated[float, Field(strict=False, gt=0)]
    """s, the fundamental period 2π/ω."""
    periods: Annotated[int, Field(strict=True, gt=0)] = 1
    """whole periods: the duration is periods × period."""
    a: Annotated[list[Row], Field(min_length=6, max_length=6)]
    """rad/s, the cosine coefficients of q̇ (one row per joint, one entry per harmonic)."""
    b: Annotated[list[Row], Field(min_length=6, max_length=6)]
    """rad/s, the sine coefficients of q̇."""

    @model_validator(mode="after")
    def _check_series(self) -> FourierSpec:
        harmonics = {len(row) for row in (*self.a, *self.b)}
        if len(harmonics) != 1:
            raise SpecValueError("a", "and 'b' must have the same number of harmonics in every row")
        if max(harmonics) > MAX_HARMONICS:  # each sample evaluates every harmonic: (samples × harmonics) arrays
            raise SpecValueError("a", f"has {max(harmonics)} harmonics per row; must be at most {MAX_HARMONICS}")
        if self.periods > MAX_COUNT:
            raise SpecValueError("periods", f"must be at most {MAX_COUNT:g} (got {self.periods})")
        if self.period * self.periods > MAX_TIME:
            raise SpecValueError("periods", f"× period: the path lasts {self.period * self.periods:g} s in total; "
                               f"must be at most {MAX_TIME:g} s (about 11.6 days)")
        a, b = np.array(self.a, dtype=float), np.array(self.b, dtype=float)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(self.home))):
            raise SpecValueError("a", "'b' and 'home' must be finite numbers")
        l = np.arange(1, a.shape[1] + 1)  # noqa: E741 - the harmonic index of the literature
        v0, acc0 = np.abs(a.sum(axis=1)), np.abs((2 * np.pi / self.period) * (b * l).sum(axis=1))
        if v0.max() > REST_TOLERANCE or acc0.max() > REST_TOLERANCE:
            j = int(np.argmax(np.maximum(v0, acc0)))
            raise SpecValueError(
                "a", f"and 'b' must start at rest: joint {j + 1} has q̇(0) = {a[j].sum():.3g} rad/s, "
                f"q̈(0) = {(2 * np.pi / self.period) * (b[j] * l).sum():.3g} rad/s² (need Σa = 0 and Σ l·b = 0)")
        return self


def fourier_joint_path(spec: FourierSpec, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, q̈)`` of the series at times ``t`` (N, 6 each), clipped to ``[0, duration]`` at rest."""
    a, b = np.array(spec.a, dtype=float), np.array(spec.b, dtype=float)
    return series(np.asarray(spec.home, dtype=float), a, b, 2 * np.pi / spec.period,
                  np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, spec.period * spec.periods))


def series(home: np.ndarray, a: np.ndarray, b: np.ndarray, omega: float,
           t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Fourier series of the module docstring: coefficients (6, L), times (N,) → (q, q̇, q̈) (N, 6)."""
    wl = omega * np.arange(1, a.shape[1] + 1)  # (L,)
    s, c = np.sin(t[:, None] * wl[None, :]), np.cos(t[:, None] * wl[None, :])  # (N, L)
    q0 = home + (b / wl).sum(axis=1)
    q = q0 + s @ (a / wl).T - c @ (b / wl).T
    qd = c @ a.T + s @ b.T
    qdd = -s @ (a * wl).T + c @ (b * wl).T
    return q, qd, qdd


@cache
def _kinematics(robot: str) -> tuple[pin.Model, int]:
    bot = load_robot(robot)
    return bot.model, bot.ee_frame_id


@dataclass(frozen=True, eq=False)
class FourierTrajectory(Trajectory):
    """The EE reference of a joint-space Fourier path (forward kinematics with analytic derivatives)."""

    spec: FourierSpec
    p0: np.ndarray
    r0: np.ndarray
    scale: float
    name: str = ""
    duration: float = 0.0
    closed: bool = True
    breakpoints: tuple[float, ...] = field(default=())

    def joint_path(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return fourier_joint_path(self.spec, t)

    def sample(self, t: np.ndarray) -> Samples:
        """Pose, twist and twist derivative at times ``t`` (clipped to [0, duration], at rest outside)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"sample() takes a 1-D array of times, got shape {t.shape}")
        model, fid = _kinematics(self.spec.robot)
        data = model.createData()
        q, qd, qdd = self.joint_path(t)
        hold = (t < 0.0) | (t > self.duration)
        qd[hold], qdd[hold] = 0.0, 0.0
        pin.framesForwardKinematics(model, data, np.asarray(self.spec.home, dtype=float))
        home = data.oMf[fid]
        p_home, offset = home.translation.copy(), home.rotation.T @ self.r0
        n = t.size
        p, R = np.zeros((n, 3)), np.zeros((n, 3, 3))
        v, w, acc, dw = (np.zeros((n, 3)) for _ in range(4))
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        for k in range(n):
            pin.forwardKinematics(model, data, q[k], qd[k], qdd[k])
            oMf = pin.updateFramePlacement(model, data, fid)
            p[k] = self.p0 + self.scale * (oMf.translation - p_home)
            R[k] = oMf.rotation @ offset
            twist = pin.getFrameVelocity(model, data, fid, lwa)
            a = pin.getFrameClassicalAcceleration(model, data, fid, lwa)
            v[k], w[k] = self.scale * twist.linear, twist.angular
            acc[k], dw[k] = self.scale * a.linear, a.angular
        return Samples(t=t, p=p, R=R, v=v, w=w, a=acc, dw=dw)


def build_fourier(spec: FourierSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> FourierTrajectory:
    """The task-space reference of a Fourier joint path, relative to the home pose ``(p0, R0)``.

    C²: the series is analytic; it starts with q̇ = q̈ = 0 (checked by the spec) and,
    periodic, ends so after whole periods; forward kinematics is analytic in q.
    """
    duration = spec.period * spec.periods
    return FourierTrajectory(
        spec=spec, p0=np.asarray(p0, dtype=float), r0=np.asarray(r0, dtype=float), scale=float(scale),
        name=spec.name, duration=float(duration), closed=True,
        breakpoints=tuple(float(x) for x in spec.period * np.arange(spec.periods + 1)),
    )
