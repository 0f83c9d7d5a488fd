"""Excitation trajectory design (docs/design.md §8): a Fourier joint path that makes θ identifiable.

The path is a finite Fourier series per joint around home (Swevers et al. 1997,
:mod:`darc_cli.trajectories.fourier`). Starting at rest at home is built in by
constraint elimination: with free coefficients ``aᵢₗ, bᵢₗ`` for harmonics ``l ≥ 2``,
``aᵢ₁ = −Σₗ₌₂ aᵢₗ`` gives ``q̇(0) = 0`` and ``bᵢ₁ = −Σₗ₌₂ l·bᵢₗ`` gives ``q̈(0) = 0``;
``q(0) = home`` is the series' offset. Periodic, it is home at rest after each period.

The coefficients minimize ``log cond(W)``, ``W = ∫ Y_dᵀ Y_d dt`` over one period with
each parameter scaled by its bound width (the measure `darc trajectories check`
reports), with SciPy's SLSQP, subject to (all with margin, on a time grid):

- joint position limits (minus the robot's ``limit_margin``) and an excursion bound
  ``|q − home| ≤ excursion`` (keeps the arm near its working pose),
- joint speed ``|q̇| ≤ velocity_fraction · v_max``, acceleration ``|q̈| ≤ max_acceleration``,
- torque ``|τ| ≤ torque_fraction · τ_max`` with ``τ`` the nominal model carrying the
  rated payload plus the robot's default friction,
- manipulability / reach ``σ_min(J) ≥ manipulability`` (a stretched arm is singular).

``W`` and the torques come from a coarse grid (``samples`` per period): the optimizer
needs hundreds of evaluations, each one pass of Pinocchio regressors over the grid.
The result is then checked by the same feasibility pass a simulation runs, at 100 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from darc_cli.errors import DarcError
from darc_cli.identification import default_bounds, information_matrix
from darc_cli.trajectories.fourier import series

if TYPE_CHECKING:
    from darc_cli.robot import Robot

__all__ = ["Design", "DesignLimits", "design_excitation", "spec_toml"]

#: the optimizer's result must satisfy every constraint to this (relative to the limit)
FEASIBLE_TOL = 1e-6
#: a design whose W is this ill-conditioned excites nothing useful: refuse it
MAX_CONDITION = 1e10


@dataclass(frozen=True)
class DesignLimits:
    """The limits a design respects (fractions of the robot's, absolute where the robot has none)."""

    velocity_fraction: float = 0.5
    max_acceleration: float = 3.0  # rad/s² (URDFs carry no acceleration limits)
    torque_fraction: float = 0.8
    excursion: float = 1.2  # rad around home
    manipulability: float | None = None  # σ_min(J) floor; None: 3 × the robot's singular threshold

    def check(self) -> None:
        for name in ("velocity_fraction", "torque_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= 1):
                raise DarcError(f"--{name.replace('_', '-')} must be in (0, 1] (got {value:g})",
                                "a fraction of the robot's limit, e.g. 0.5")
        for name in ("max_acceleration", "excursion"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DarcError(f"--{name.replace('_', '-')} must be > 0 (got {value:g})",
                                "the path cannot move within a zero limit")
        if self.manipulability is not None and not (math.isfinite(self.manipulability) and self.manipulability >= 0):
            raise DarcError(f"--manipulability must be ≥ 0 (got {self.manipulability:g})", "e.g. 0.06")


@dataclass(frozen=True)
class Design:
    """An optimized excitation path and what it achieves."""

    robot: str
    parameter_set: str
    home: np.ndarray
    period: float
    periods: int
    a: np.ndarray  # (6, L)
    b: np.ndarray  # (6, L)
    condition: float  # scaled cond(W) of the coarse grid the optimizer saw
    initial_condition: float
    iterations: int
    evaluations: int
    limits: DesignLimits
    message: str

    @property
    def duration(self) -> float:
        return self.period * self.periods


class _Problem:
    """One evaluation of a candidate: W and every constraint from a single pass over the grid (memoized)."""

    def __init__(self, robot: Robot, parameter_set: str, period: float, harmonics: int, samples: int,
                 limits: DesignLimits) -> None:
        from darc_cli.taskspace import Payload, TaskSpaceModel, attach_payload

        self.robot, self.parameter_set, self.harmonics = robot, parameter_set, harmonics
        self.home = robot.q_home.copy()
        self.omega = 2 * math.pi / period
        self.t = np.arange(samples) * (period / samples)
        self.dt = period / samples
        lo, hi, _, _ = default_bounds(robot, parameter_set)
        self.widths = hi - lo
        self.ts = TaskSpaceModel(robot)
        heavy = attach_payload(robot.model, robot.ee_frame_id, Payload(robot.spec.payload_limit, (0.0, 0.0, 0.05)))
        self.heavy, self.heavy_data = heavy, heavy.createData()
        self.viscous = np.array(robot.spec.friction.viscous, dtype=float)
        self.coulomb = np.array(robot.spec.friction.coulomb, dtype=float)
        self.v_s = robot.spec.friction.v_s
        self.limits = limits
        self.sigma_floor = (3.0 * robot.spec.singular_threshold if limits.manipulability is None
                            else limits.manipulability)
        m = robot.spec.limit_margin
        self.q_lo, self.q_hi = np.maximum(robot.q_min + m, self.home - limits.excursion), \
            np.minimum(robot.q_max - m, self.home + limits.excursion)
        self.v_lim = limits.velocity_fraction * robot.v_max
        self.tau_lim = limits.torque_fraction * robot.tau_max
        self.evaluations = 0
        self._cache: dict[bytes, tuple[float, np.ndarray]] = {}

    # x holds the free coefficients: per joint, a_il then b_il for l = 2..L
    def coefficients(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        L = self.harmonics
        free = x.reshape(6, 2, L - 1)
        a, b = np.zeros((6, L)), np.zeros((6, L))
        a[:, 1:], b[:, 1:] = free[:, 0], free[:, 1]
        a[:, 0] = -a[:, 1:].sum(axis=1)  # q̇(0) = 0
        b[:, 0] = -(b[:, 1:] * np.arange(2, L + 1)).sum(axis=1)  # q̈(0) = 0
        return a, b

    def evaluate(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``(log cond W, constraints ≥ 0)``."""
        key = np.asarray(x, dtype=float).tobytes()
        if key in self._cache:
            return self._cache[key]
        self.evaluations += 1
        a, b = self.coefficients(x)
        q, qd, qdd = series(self.home, a, b, self.omega, self.t)
        n = self.t.size
        Y = np.zeros((n, 6, self.widths.size))
        tau = np.zeros((n, 6))
        sig = np.zeros(n)
        for k in range(n):
            J = self.ts.jacobian(q[k])
            sig[k] = np.linalg.svd(J, compute_uv=False)[-1]
            Y[k] = np.linalg.solve(J.T, self.ts.Y_theta(q[k], qd[k], qdd[k], self.parameter_set, self.v_s))
            tau[k] = pin.rnea(self.heavy, self.heavy_data, q[k], qd[k], qdd[k])
        tau += self.viscous * qd + self.coulomb * np.tanh(qd / self.v_s)
        W = information_matrix(Y, self.dt, self.widths)
        eig = np.linalg.eigvalsh(0.5 * (W + W.T))
        top = max(float(eig[-1]), 1e-300)
        objective = math.log(top) - math.log(max(float(eig[0]), 1e-16 * top))
        # Kinematic limits through the series' amplitude bounds (smooth, and valid at every instant,
        # not only on the grid): |q̇ᵢ| ≤ Σₗ ‖(aᵢₗ, bᵢₗ)‖, |q̈ᵢ| ≤ Σₗ ωl‖·‖, |qᵢ − qᵢ₀| ≤ Σₗ ‖·‖/(ωl).
        wl = self.omega * np.arange(1, self.harmonics + 1)
        amp = np.sqrt(a * a + b * b + 1e-18)
        centre = self.home + (b / wl).sum(axis=1)
        reach = (amp / wl).sum(axis=1)
        cons = np.concatenate([
            (centre - reach - self.q_lo) / self.limits.excursion,
            (self.q_hi - centre - reach) / self.limits.excursion,
            1.0 - amp.sum(axis=1) / self.v_lim,
            1.0 - (amp * wl).sum(axis=1) / self.limits.max_acceleration,
            (1.0 - np.abs(tau) / self.tau_lim).ravel(),
            sig / self.sigma_floor - 1.0,
        ])
        self._cache[key] = (objective, cons)
        return objective, cons


def _default_period(duration: float) -> float:
    """At most 10 s per period, a whole number of periods in the duration."""
    return duration / max(1, math.ceil(duration / 10.0 - 1e-9))


def check_arguments(parameter_set: str, duration: float, period: float | None, *, harmonics: int, samples: int,
                    limits: DesignLimits, seed: int, maxiter: int) -> tuple[float, int]:
    """``(period, periods)`` of a design, or DarcError naming the ``darc trajectories design`` flag at fault.

    Checked before any work, so a bad option is the command's only output.
    """
    from darc_cli.flags import whole_number
    from darc_cli.taskspace import PARAMETER_SETS

    limits.check()
    if parameter_set not in PARAMETER_SETS:
        raise DarcError(f"--parameters {parameter_set}: unknown parameter set",
                        f"pass --parameters with one of: {', '.join(PARAMETER_SETS)}")
    if not (math.isfinite(duration) and duration > 0):
        raise DarcError(f"--duration must be a finite number > 0 s (got {duration:g})", "e.g. --duration 30")
    period = _default_period(duration) if period is None else float(period)
    if not (math.isfinite(period) and period > 0):
        raise DarcError(f"--period must be a finite number > 0 s (got {period:g})", "e.g. --period 10")
    if duration < period * (1 - 1e-9):
        raise DarcError(f"--duration {duration:g} s is shorter than one period ({period:g} s)",
                        "give a duration of at least one period, or a shorter --period")
    periods = round(duration / period)
    if abs(periods * period - duration) > 1e-6 * duration:
        raise DarcError(f"--duration {duration:g} s is not a whole number of periods of {period:g} s",
                        f"use --duration {max(1, periods) * period:g} or a period that divides it")
    if not 2 <= harmonics <= 20:
        raise DarcError(f"--harmonics must be between 2 and 20 (got {harmonics})", "pass e.g. --harmonics 5")
    if samples < 4 * harmonics:
        raise DarcError(f"samples={samples} is too coarse for {harmonics} harmonics", f"use ≥ {4 * harmonics}")
    whole_number(seed, "--seed", 0, "0")
    whole_number(maxiter, "--maxiter", 1, "100", high=100_000)
    return period, periods


def design_excitation(robot: Robot, parameter_set: str, duration: float, period: float | None = None, *,
                      harmonics: int = 5, samples: int = 100, limits: DesignLimits | None = None,
                      seed: int = 0, maxiter: int = 150) -> Design:
    """Optimize a Fourier excitation path for ``parameter_set`` on ``robot`` (DarcError when infeasible).

    Deterministic: the start is drawn from ``seed`` and SLSQP is deterministic.
    """
    from scipy.optimize import minimize

    limits = limits or DesignLimits()
    period, periods = check_arguments(parameter_set, duration, period, harmonics=harmonics, samples=samples,
                                      limits=limits, seed=seed, maxiter=maxiter)
    problem = _Problem(robot, parameter_set, period, harmonics, samples, limits)
    _check_start(problem)
    x0 = _start(problem, seed)
    f0, _ = problem.evaluate(x0)
    best = [x0, f0]

    iterates: list[np.ndarray] = []

    def keep_best(x: np.ndarray) -> None:  # SLSQP's iterates may be infeasible: remember the best feasible one
        iterates.append(x.copy())
        f, c = problem.evaluate(x)
        if c.min() >= 0 and f < best[1]:
            best[:] = [x.copy(), f]

    result = minimize(
        lambda x: problem.evaluate(x)[0], x0, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: problem.evaluate(x)[1]}],
        options={"maxiter": maxiter, "ftol": 1e-7}, callback=keep_best,
    )
    keep_best(result.x)
    x = result.x
    for _ in range(60):  # an infeasible end point: shrink it towards home until every limit holds
        if problem.evaluate(x)[1].min() >= 0:
            keep_best(x)
            break
        x = 0.98 * x
    if best[1] >= f0:  # nothing feasible improved on the start: look back along each step from the best point
        for step in iterates:
            for s in (0.5, 0.25, 0.125):
                y = best[0] + s * (step - best[0])
                f, c = problem.evaluate(y)
                if c.min() >= 0:
                    if f < best[1]:
                        best[:] = [y, f]
                    break
    x, f = best
    c = problem.evaluate(x)[1]
    if not np.all(np.isfinite(c)) or c.min() < -FEASIBLE_TOL or f >= f0 - 1e-12:
        more = f"raise --maxiter (SLSQP stopped at its {maxiter} iterations), " if result.status == 9 else ""
        raise DarcError(
            f"the optimizer did not reach a feasible point better than its start after {result.nit} iterations "
            f"({result.message})", f"{more}loosen the limits or change --seed; nothing was written")
    cond = math.exp(f)
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise DarcError(f"the limits are too tight to excite θ = {parameter_set}: the best path found has "
                        f"cond(W) = {cond:.3g}", "loosen the limits (speed, acceleration, torque, excursion)")
    a, b = problem.coefficients(x)
    return Design(robot.name, parameter_set, problem.home, period, periods, a, b, cond, math.exp(f0),
                  int(result.nit), problem.evaluations, limits, str(result.message))


def _check_start(problem: _Problem) -> None:
    """Limits that home itself violates leave no path at all: say so before optimizing."""
    robot, home = problem.robot, problem.home
    J = problem.ts.jacobian(home)
    sig = float(np.linalg.svd(J, compute_uv=False)[-1])
    if sig < problem.sigma_floor:
        raise DarcError(f"home is too close to a singularity for the design: σ_min(J) = {sig:.3g} < "
                        f"{problem.sigma_floor:.3g}", "lower --manipulability")
    g = pin.rnea(problem.heavy, problem.heavy_data, home, np.zeros(6), np.zeros(6))
    over = np.flatnonzero(np.abs(g) > problem.tau_lim)
    if over.size:
        j = int(over[0])
        raise DarcError(f"the limits are too tight for any excitation: holding the rated payload at home already "
                        f"needs {abs(g[j]):.3g} N·m on joint {j + 1}, above {problem.tau_lim[j]:.3g} N·m",
                        "raise --torque-fraction")
    if np.any(problem.q_lo >= problem.home) or np.any(problem.q_hi <= problem.home):
        raise DarcError("home lies outside the joint limits minus their margin", f"check {robot.name}'s home")


def _start(problem: _Problem, seed: int) -> np.ndarray:
    """A random feasible start: coefficients drawn from ``seed``, shrunk until every constraint holds."""
    rng = np.random.default_rng(seed)
    L = problem.harmonics
    x = rng.standard_normal(6 * 2 * (L - 1)) * 0.2
    for _ in range(40):
        _, c = problem.evaluate(x)
        if c.min() > 0.05:
            return x
        x = 0.7 * x
    raise DarcError("the limits are too tight for any excitation: even a tiny motion around home violates them",
                    "loosen --velocity-fraction, --max-acceleration, --torque-fraction or --excursion")


#: the mean time constant (s) the suggested Γ gives every parameter
SUGGESTED_TIME_CONSTANT = 0.8


def suggested_gamma(robot: Robot, desired: Any) -> np.ndarray:
    """Γ with every parameter's mean time constant [A⁻¹]ᵢᵢ/Γᵢ equal to :data:`SUGGESTED_TIME_CONSTANT` on
    the path (the linearized adaptation law of :mod:`darc_cli.identification`, the robot's default gains)."""
    from darc_cli.identification import robot_prediction

    _, _, _, g0 = default_bounds(robot, desired.parameter_set)
    return g0 * robot_prediction(robot, desired, gamma=g0).time_constants / SUGGESTED_TIME_CONSTANT


def versus(other: str, value: float, condition: float) -> str:
    """``other``'s scaled cond(W) against the design's, said the right way round (lower is better):
    ``lissajous: 1.2e+05 (this design is 15.5× better)`` or ``… (15.5× worse)``."""
    if not (math.isfinite(value) and math.isfinite(condition) and value > 0 and condition > 0):
        return f"{other}: {value:.4g}"
    if math.isclose(value, condition, rel_tol=1e-3):
        return f"{other}: {value:.4g} (as good as this design)"
    better = value > condition
    factor = value / condition if better else condition / value
    return f"{other}: {value:.4g} (this design is {factor:.3g}× {'better' if better else 'worse'})"


def spec_toml(design: Design, name: str, condition: float, reference: dict[str, float] | None = None,
              gamma: np.ndarray | None = None) -> str:
    """The trajectory spec (kind ``fourier``) of a design, with its numbers in the header."""
    lim = design.limits
    lines = [
        f"# Excitation path designed by `darc trajectories design` for {design.robot}, parameter set "
        f"'{design.parameter_set}' (docs/design.md §8).",
        f"# Scaled cond(∫Y_dᵀY_d dt) = {condition:.4g} (sampled at 100 Hz, the measure `darc trajectories check` "
        "prints).",
    ]
    for other, value in (reference or {}).items():
        lines.append(f"# For comparison, {versus(other, value, condition)}.")
    sigma = "3 × the robot's singular threshold" if lim.manipulability is None else f"{lim.manipulability:g}"
    lines += [
        f"# Limits: |q̇| ≤ {lim.velocity_fraction:g} v_max, |q̈| ≤ {lim.max_acceleration:g} rad/s², "
        f"|τ| ≤ {lim.torque_fraction:g} τ_max (rated payload), |q − home| ≤ {lim.excursion:g} rad, "
        f"σ_min(J) ≥ {sigma}.",
        f"# SLSQP: {design.iterations} iterations, {design.evaluations} evaluations; coarse-grid cond "
        f"{design.initial_condition:.3g} → {design.condition:.3g}.",
        *([] if gamma is None else [
            f"# Γ giving every parameter a {SUGGESTED_TIME_CONSTANT:g} s mean time constant on this path (linearized "
            "law, default gains; controller.gamma):",
            f"#   [{', '.join(f'{x:.3g}' for x in gamma)}]"]),
        'kind = "fourier"',
        f'name = "{name}"',
        f'description = "Fourier excitation for {design.parameter_set} on {design.robot}, '
        f'{design.periods} × {design.period:g} s, cond {condition:.3g}"',
        f'robot = "{design.robot}"',
        f"home = [{', '.join(repr(float(x)) for x in design.home)}]",
        f"period = {design.period!r}",
        f"periods = {design.periods}",
        "a = [",
        *(f"    [{', '.join(repr(float(x)) for x in row)}]," for row in design.a),
        "]",
        "b = [",
        *(f"    [{', '.join(repr(float(x)) for x in row)}]," for row in design.b),
        "]",
    ]
    from darc_cli.robot import shipped_robot_names

    for other in shipped_robot_names():  # a joint path is one robot's: others would track a foreign path
        if other != design.robot:
            lines += ["", f"[robots.{other}]", f'skip = "designed for {design.robot}: design one for {other} with '
                      f'`darc trajectories design --robot {other}`"']
    return "\n".join(lines) + "\n"


def write_spec(path: Path, text: str) -> None:
    """Write atomically: a failure leaves no half-written spec behind."""
    from darc_cli.outputs import atomic_write

    with atomic_write(path) as (tmp,):
        tmp.write_text(text, encoding="utf-8")
