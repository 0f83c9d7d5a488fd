"""The simulated robot: truth model, disturbances, sensing, integrator (DESIGN.md §4).

The plant builds its *own* model from a copy of the nominal one — link
inertial parameters scaled, payload attached — and never sees the controller.
Dynamics (joint space, equivalent to Eq. 1 with ``d`` the EE wrench)::

    M(q) q̈ + C(q, q̇) q̇ + g(q) + τ_f(q̇) + J(q)ᵀ d = τ_applied

integrated by classic RK4 (:func:`rk4_tableau`) with ``substeps`` steps per
control period, the torque held (zero-order hold). darc's robots have nq = nv,
where the configuration manifold is a vector space (``pin.integrate`` is addition).
The disturbance is sampled at the control rate and held over the period too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from darc_cli.config import DisturbanceConfig, RunConfig, SensingConfig
from darc_cli.robot import Robot
from darc_cli.taskspace import LWA, Payload, attach_payload, payload_parameters

__all__ = ["Plant", "disturbance_profile", "rk4_tableau", "true_parameters"]


def _scaled_model(robot: Robot, link_scale: tuple[float, ...]) -> pin.Model:
    model = pin.Model(robot.model)
    for j in range(1, model.njoints):
        scale = link_scale[model.joints[j].idx_v]
        if scale != 1.0:
            # Scaling all 10 parameters of a body keeps it physically consistent (same COM).
            model.inertias[j] = pin.Inertia.FromDynamicParameters(model.inertias[j].toDynamicParameters() * scale)
    return model


def _payload(cfg: RunConfig) -> Payload:
    p = cfg.plant.payload
    return Payload(mass=float(p.mass or 0.0), com=tuple(p.com), inertia=tuple(p.inertia))  # type: ignore[arg-type]


def true_parameters(robot: Robot, cfg: RunConfig, names: tuple[str, ...], steps: int) -> np.ndarray:
    """θ_true at every control step, ordered like ``names`` (payload, then friction).

    Payload entries are those of the load in the last joint's frame while it is
    attached (zero before the pick and after the place); friction entries are the
    plant's viscous and Coulomb coefficients.
    """
    theta = np.zeros((steps, len(names)))
    col = 0
    if any(n.startswith("payload.") for n in names):
        pay = payload_parameters(robot.model, robot.ee_frame_id, _payload(cfg))
        attached = _attached(cfg, steps)
        theta[:, :10] = attached[:, None] * pay[None, :]
        col = 10
    if any(n.startswith("fv.") for n in names):
        theta[:, col : col + 6] = cfg.plant.viscous
        theta[:, col + 6 : col + 12] = cfg.plant.coulomb
    return theta


def _attached(cfg: RunConfig, steps: int) -> np.ndarray:
    t = np.arange(steps) * cfg.dt
    p = cfg.plant.payload
    on = np.ones(steps, dtype=bool) if p.pick_time is None else t >= p.pick_time - 1e-12
    if p.place_time is not None:
        on &= t < p.place_time - 1e-12
    return on & (float(p.mass or 0.0) > 0)


def disturbance_profile(cfg: DisturbanceConfig, rate: float, steps: int, rng: np.random.Generator) -> np.ndarray:
    """The EE wrench ``d`` (N, 6) at each control step; ``random`` is seeded, low-pass filtered noise."""
    t = np.arange(steps) / rate
    amp = np.array(cfg.wrench, dtype=float)
    active = t >= cfg.start - 1e-12
    if cfg.duration is not None:
        active &= t < cfg.start + cfg.duration - 1e-12
    if cfg.kind == "none":
        return np.zeros((steps, 6))
    if cfg.kind == "constant":
        return np.tile(amp, (steps, 1))
    if cfg.kind == "step":
        return active[:, None] * amp[None, :]
    if cfg.kind == "impulse":
        width = cfg.duration if cfg.duration is not None else 1.0 / rate
        pulse = (t >= cfg.start - 1e-12) & (t < cfg.start + max(width, 1.0 / rate) - 1e-12)
        return pulse[:, None] * amp[None, :]
    if cfg.kind == "sine":
        phase = 2 * np.pi * cfg.frequency * (t - cfg.start)
        return (active * np.sin(phase))[:, None] * amp[None, :]
    # random: white noise through a 2nd-order Butterworth, rescaled to unit variance
    # so `wrench` is the standard deviation per axis whatever the bandwidth.
    from scipy import signal  # here, not at the top: it costs ≈ 75 MB and 0.5 s, for this one kind

    white = rng.standard_normal((steps, 6))
    nyquist = 0.5 * rate
    b, a = signal.butter(2, min(cfg.bandwidth / nyquist, 0.99))
    colored = signal.lfilter(b, a, white, axis=0)
    std = colored.std(axis=0)
    std[std == 0] = 1.0
    return active[:, None] * (colored / std) * amp[None, :]


@dataclass
class Sensing:
    """Encoder quantization and velocity noise, noise drawn up front from the run's seed."""

    resolution: float
    velocity_noise: np.ndarray  # (N, 6)

    def measure(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q_m = np.round(q / self.resolution) * self.resolution if self.resolution > 0 else q
        return q_m, v + self.velocity_noise[k]


def sensing(cfg: SensingConfig, steps: int, rng: np.random.Generator) -> Sensing:
    noise = rng.standard_normal((steps, 6)) * cfg.velocity_noise if cfg.velocity_noise > 0 else np.zeros((steps, 6))
    return Sensing(cfg.encoder_resolution, noise)


class Plant:
    """Truth model + RK4 integrator. State ``(q, v)``; ``step`` advances one control period."""

    def __init__(self, robot: Robot, cfg: RunConfig, q0: np.ndarray, v0: np.ndarray | None = None) -> None:
        self.robot = robot
        self.cfg = cfg
        steps = cfg.steps()
        base = _scaled_model(robot, cfg.plant.link_scale)
        payload = _payload(cfg)
        self.model_empty = base
        self.model_loaded = attach_payload(base, robot.ee_frame_id, payload)
        self.attached = _attached(cfg, steps)
        self.data_empty = self.model_empty.createData()
        self.datas_empty = [self.model_empty.createData() for _ in range(4)]
        self.datas_loaded = [self.model_loaded.createData() for _ in range(4)]
        self.fid = robot.ee_frame_id
        self.viscous = np.array(cfg.plant.viscous, dtype=float)
        self.coulomb = np.array(cfg.plant.coulomb, dtype=float)
        # The regressor's Coulomb column is tanh(q̇_d/v_s) with the robot's v_s (DESIGN.md §8): the same law
        # here keeps the truth in its span; another plant.coulomb_v_s puts it outside.
        self.v_s = cfg.plant.coulomb_v_s or robot.spec.friction.v_s
        self.inv_vs = 1.0 / self.v_s
        self.has_friction = bool(np.any(self.viscous) or np.any(self.coulomb))
        self.tau_max = robot.tau_max.copy()
        self.saturation = cfg.plant.saturation
        rng = np.random.default_rng(cfg.seed)
        # Separate streams per source so adding noise never changes the disturbance draw.
        rng_d, rng_s = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(2))
        self.d = disturbance_profile(cfg.disturbance, cfg.rate, steps, rng_d)
        self.wrench_on = np.any(self.d, axis=1)  # steps whose Jᵀd term is not zero
        self.sensing = sensing(cfg.sensing, steps, rng_s)
        #: exact encoders, noiseless velocity: the measured state is the state itself
        self.ideal_sensing = self.sensing.resolution == 0 and not np.any(self.sensing.velocity_noise)
        self.h = cfg.dt / cfg.plant.substeps
        self.substeps = cfg.plant.substeps
        self._stages, self._end = rk4_tableau(self.h, self.inv_vs)
        self._slots = np.zeros((6, 6))
        self.q = np.array(q0, dtype=float)
        self.v = np.zeros(6) if v0 is None else np.array(v0, dtype=float)

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True EE position and rotation (kinematics do not depend on the payload)."""
        pin.framesForwardKinematics(self.model_empty, self.data_empty, self.q)
        oMf = self.data_empty.oMf[self.fid]
        return oMf.translation, oMf.rotation

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """Actuator limits: ``(applied τ, whether any joint saturated)``."""
        # count_nonzero: half the cost of .all() on a 6-vector, and this runs every step
        if not self.saturation or not np.count_nonzero(np.abs(tau) > self.tau_max):
            return tau, False
        return np.minimum(np.maximum(tau, -self.tau_max), self.tau_max), True

    def measure(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders and velocity estimate report at step k (the state itself when ideal).

        The returned arrays are never modified later: ``step`` rebinds the state."""
        if self.ideal_sensing:
            return self.q, self.v
        return self.sensing.measure(k, self.q, self.v)

    def step(self, k: int, tau: np.ndarray) -> None:
        """Advance one control period with ``tau`` held; the disturbance ``d[k]`` held too.

        Classic RK4 on ``x = (q, q̇)``, written for a second-order system: every stage's
        ``(q_i, q̇_i, q̇_i / v_s)`` and the step's end are linear in the slots
        ``[q, q̇, a₁, a₂, a₃, a₄]`` (:func:`rk4_tableau`), so each is one small matrix
        product instead of a dozen vector operations. darc's robots have nq = nv
        (checked on load), where ``pin.integrate(q, dv)`` is ``q + dv`` (tested), so the
        manifold step is this linear combination. One Pinocchio ``data`` per stage.
        """
        if self.attached[k]:
            model, datas = self.model_loaded, self.datas_loaded
        else:
            model, datas = self.model_empty, self.datas_empty
        aba, dot, force = pin.aba, np.dot, self._joint_force
        d1, d2, d3, d4 = datas
        slots, (c2, c3, c4), end = self._slots, self._stages, self._end
        q, v = self.q, self.v
        slots[0], slots[1] = q, v
        for _ in range(self.substeps):
            slots[2] = aba(model, d1, q, v, force(model, d1, k, tau, q, v, self.inv_vs * v))
            x = dot(c2, slots)
            slots[3] = aba(model, d2, x[0], x[1], force(model, d2, k, tau, x[0], x[1], x[2]))
            x = dot(c3, slots)
            slots[4] = aba(model, d3, x[0], x[1], force(model, d3, k, tau, x[0], x[1], x[2]))
            x = dot(c4, slots)
            slots[5] = aba(model, d4, x[0], x[1], force(model, d4, k, tau, x[0], x[1], x[2]))
            x = dot(end, slots)
            slots[:2] = x
            q, v = x[0], x[1]
        self.q, self.v = q, v  # rows of a fresh array: earlier measurements stay untouched

    def _joint_force(self, model: pin.Model, data: pin.Data, k: int, tau: np.ndarray, q: np.ndarray,
                     v: np.ndarray, v_over_vs: np.ndarray) -> np.ndarray:
        """``τ − τ_f(q̇) − J(q)ᵀ d[k]``: what ABA integrates at each stage (DESIGN.md §4), with only
        the terms this plant has at step ``k``."""
        u = tau
        if self.has_friction:
            u = u - self.viscous * v - self.coulomb * np.tanh(v_over_vs)
        if self.wrench_on[k]:
            u = u - np.dot(self.d[k], pin.computeFrameJacobian(model, data, q, self.fid, LWA))
        return u


def rk4_tableau(h: float, inv_vs: float) -> tuple[np.ndarray, np.ndarray]:
    """Classic RK4 for ``q̈ = a(q, q̇)`` over a step ``h`` as row combinations of the slots
    ``[q, q̇, a₁, a₂, a₃, a₄]``: ``stages[i] @ slots = (q, q̇, q̇/v_s)`` at stage ``i + 2``
    (stage 1 is the state itself) and ``end @ slots = (q(t+h), q̇(t+h))``. From
    ``k_i = (q̇_i, a_i)``::

        stage 2: (q + h/2 q̇,           q̇ + h/2 a₁)
        stage 3: (q + h/2 q̇ + h²/4 a₁, q̇ + h/2 a₂)
        stage 4: (q + h q̇ + h²/2 a₂,   q̇ + h a₃)
        end:     q + h q̇ + h²/6 (a₁ + a₂ + a₃),  q̇ + h/6 (a₁ + 2a₂ + 2a₃ + a₄)

    (the end's ``q`` row is ``h/6 (q̇₁ + 2q̇₂ + 2q̇₃ + q̇₄)`` expanded).
    """
    stages = np.zeros((3, 3, 6))
    stages[:, 0, 0] = 1.0
    stages[:, 1, 1] = 1.0
    stages[0, 0, 1], stages[0, 1, 2] = h / 2, h / 2
    stages[1, 0, 1], stages[1, 0, 2], stages[1, 1, 3] = h / 2, h * h / 4, h / 2
    stages[2, 0, 1], stages[2, 0, 3], stages[2, 1, 4] = h, h * h / 2, h
    stages[:, 2] = inv_vs * stages[:, 1]
    end = np.zeros((2, 6))
    end[0, :5] = (1.0, h, h * h / 6, h * h / 6, h * h / 6)
    end[1, 1:] = (1.0, h / 6, h / 3, h / 3, h / 6)
    return stages, end
