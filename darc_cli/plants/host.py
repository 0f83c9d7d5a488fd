"""The truth a host plant needs: every number of darc's plant, in stated units, frames and signs.

:func:`host_truth` (``Prepared.truth``) gives it as plain data, whatever the controller adapts: a
simulator of the user's own (MuJoCo, Drake, a robot rig's model) driven by ``prep.controller(t, q, v)``
builds the same plant from it and sees the same run (docs/plants.md, "The truth a host plant needs").
Nothing here is computed anew: each value is the one darc's plant uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from darc_cli.plants.truth import payload_of
from darc_cli.robot import Robot
from darc_cli.taskspace import INERTIAL_NAMES, payload_parameters

if TYPE_CHECKING:
    from darc_cli.config import RunConfig
    from darc_cli.plants.protocol import Plant
    from darc_cli.plants.truth import Truth

__all__ = ["ActuatorTruth", "FrictionTruth", "HostTruth", "PayloadTruth", "SensingTruth", "WrenchTruth",
           "host_truth"]

#: the 10 inertial parameters' order (Pinocchio's ``toDynamicParameters``, the ``payload.*`` θ)
PARAMETER_ORDER = tuple(INERTIAL_NAMES)


def _inertia_matrix(six: tuple[float, ...]) -> np.ndarray:
    ixx, iyy, izz, ixy, ixz, iyz = six
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


@dataclass(frozen=True)
class PayloadTruth:
    """The true load, rigidly on the EE link, as ``config.plant.payload`` gives it.

    ``com`` is the centre of mass in the EE frame (``ee_frame``) from that frame's origin;
    ``inertia`` is about the centre of mass, in the EE frame's axes, ordered
    ``Ixx Iyy Izz Ixy Ixz Iyz`` (MuJoCo's ``fullinertia`` order; :attr:`inertia_matrix` is the
    3 × 3). :attr:`parameters` is the same body as θ: 10 numbers in the last joint's frame
    (``joint``), about its origin, in Pinocchio's order ``m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy,
    Ixz, Iyz, Izz`` (:data:`PARAMETER_ORDER`): ``theta_true``'s ``payload.*`` columns while attached.
    On for control steps with ``pick_time ≤ t < place_time`` (``None``: from the start / never);
    a zero mass is never on.
    """

    mass: float  # kg
    com: np.ndarray  # (3,) m
    inertia: np.ndarray  # (6,) kg·m²
    ee_frame: str
    joint: str
    #: (4, 4) the EE frame's placement in the last joint's frame (the conversion between the two)
    ee_in_joint: np.ndarray
    parameters: np.ndarray  # (10,)
    pick_time: float | None
    place_time: float | None

    @property
    def inertia_matrix(self) -> np.ndarray:
        """(3, 3) kg·m², about the CoM, EE frame axes."""
        return _inertia_matrix(tuple(self.inertia))

    @property
    def com_in_joint(self) -> np.ndarray:
        """(3,) m, the CoM in the last joint's frame."""
        return self.ee_in_joint[:3, :3] @ self.com + self.ee_in_joint[:3, 3]  # type: ignore[no-any-return]

    @property
    def inertia_matrix_in_joint(self) -> np.ndarray:
        """(3, 3) kg·m², about the CoM, the last joint's frame axes."""
        R = self.ee_in_joint[:3, :3]
        return R @ self.inertia_matrix @ R.T  # type: ignore[no-any-return]


@dataclass(frozen=True)
class FrictionTruth:
    """Joint friction ``τ_f = viscous ∘ q̇ + coulomb ∘ tanh(q̇ / v_s)`` (N·m), subtracted from τ.

    ``coulomb_law`` is ``"tanh"`` (the Pinocchio plant's, and MuJoCo's with
    ``plant.mujoco.coulomb = "tanh"``) or ``"frictionloss"`` (MuJoCo's constraint-based dry
    friction of magnitude ``coulomb``; ``v_s`` unused)."""

    viscous: np.ndarray  # (6,) N·m·s/rad
    coulomb: np.ndarray  # (6,) N·m
    v_s: float  # rad/s
    coulomb_law: str


@dataclass(frozen=True)
class WrenchTruth:
    """The EE wrench ``d`` of Eq. 1: ``(fx, fy, fz, mx, my, mz)`` in N and N·m, axes of the world
    frame, applied at the EE frame's origin; it is what the robot exerts on its surroundings, so the
    plant feels ``−d``: ``M q̈ + … + Jᵀ d = τ`` with ``J`` the EE Jacobian in Pinocchio's
    ``LOCAL_WORLD_ALIGNED`` (MuJoCo: ``xfrc_applied = −d`` on a massless body at the EE point).
    Held over each control period; :meth:`rows` gives steps ``[k0, k1)``."""

    _truth: Truth = field(repr=False)
    frame: str = "world axes at the EE frame's origin"
    sign: str = "wrench on the environment: the plant applies −d"

    def rows(self, k0: int, k1: int) -> np.ndarray:
        """(k1 − k0, 6) ``d`` at control steps ``[k0, k1)`` (drawn window by window, the plant's bits)."""
        return self._truth.d_rows(k0, k1)


@dataclass(frozen=True)
class SensingTruth:
    """What the controller is given instead of ``(q, q̇)``.

    ``q_m = round(q / encoder_resolution) · encoder_resolution`` (0: exact). Velocity: with
    ``velocity_cutoff = 0``, ``q̇ + noise`` (:meth:`noise_rows`, rad/s, white, std
    ``velocity_noise``); else the finite difference of ``q_m`` through a first-order low-pass at
    ``velocity_cutoff`` Hz, plus the same noise (:class:`~darc_cli.plants.truth.Sensing`).
    ``ideal``: the measured state is the state itself (no quantization, noise or filter; what the
    plant's ``ideal_sensing`` says). ``motor_encoder``: with elastic joints, the encoders read the
    motor side."""

    encoder_resolution: float  # rad per count
    velocity_noise: float  # rad/s
    velocity_cutoff: float  # Hz
    ideal: bool
    motor_encoder: bool
    _truth: Truth = field(repr=False)

    def noise_rows(self, k0: int, k1: int) -> np.ndarray:
        """(k1 − k0, 6) rad/s, the velocity noise added at control steps ``[k0, k1)``."""
        return self._truth.noise_rows(k0, k1)


@dataclass(frozen=True)
class ActuatorTruth:
    """Commanded τ → applied τ: clipped to ``±tau_max`` when ``saturation``, then delayed by
    ``delay_steps`` control periods (``actuation_delay`` s), then a first-order lag of time constant
    ``lag`` per joint (s, 0: none) (:class:`~darc_cli.plants.truth.Actuators`); held over the period."""

    tau_max: np.ndarray  # (6,) N·m
    saturation: bool
    actuation_delay: float  # s
    delay_steps: int
    lag: np.ndarray  # (6,) s


@dataclass(frozen=True)
class HostTruth:
    """Every number darc's plant uses, whatever the controller (see the module docstring).

    Rigid dynamics ``M(q) q̈ + C q̇ + g + τ_f(q̇) + Jᵀ d = τ_applied`` of the robot's URDF with
    each link's inertial parameters × ``link_scale`` (per joint it moves with), the payload on the
    EE link, ``armature`` (kg·m², reflected rotor inertia added to ``M``'s diagonal), ``gravity``
    (m/s², world frame); integrated by RK4, ``substeps`` per control period ``dt``, τ and ``d``
    held; from ``(q0, v0)``. ``elasticity``: the elastic joints' settings when enabled (the
    armature is then the motor's inertia).
    """

    engine: str
    rate: float  # Hz
    dt: float  # s
    steps: int
    substeps: int
    q0: np.ndarray  # (6,) rad
    v0: np.ndarray  # (6,) rad/s
    gravity: np.ndarray  # (3,) m/s²
    armature: np.ndarray  # (6,) kg·m²
    link_scale: np.ndarray  # (6,)
    payload: PayloadTruth
    friction: FrictionTruth
    wrench: WrenchTruth
    sensing: SensingTruth
    actuators: ActuatorTruth
    elasticity: dict[str, object]
    joint_names: tuple[str, ...]
    _truth: Truth = field(repr=False)

    def attached(self, k0: int, k1: int) -> np.ndarray:
        """(k1 − k0,) bool, whether the payload is on at control steps ``[k0, k1)``."""
        return self._truth.attached_rows(k0, k1)

    def theta(self, names: tuple[str, ...] | list[str]) -> np.ndarray:
        """The plant's value of the named parameters (``payload.*``, ``fv.<joint>``, ``fc.<joint>``)
        while the payload is on: any θ, not only the controller's."""
        out = []
        for name in names:
            group, _, key = name.partition(".")
            if group == "payload":
                out.append(self.payload.parameters[PARAMETER_ORDER.index(key)])
            else:
                j = self.joint_names.index(key)
                out.append((self.friction.viscous if group == "fv" else self.friction.coulomb)[j])
        return np.array(out, dtype=float)


def host_truth(robot: Robot, cfg: RunConfig, plant: Plant) -> HostTruth:
    """The :class:`HostTruth` of a prepared run (its config, robot and truth plant)."""
    from darc_cli.plants.truth import Truth

    truth = getattr(plant, "truth", None)
    if not isinstance(truth, Truth):  # a plant of the user's own: the same profiles from the config
        truth = Truth(cfg)
    p = cfg.plant
    pay = payload_of(cfg)
    frame = robot.model.frames[robot.ee_frame_id]
    joint = robot.model.names[frame.parentJoint]
    payload = PayloadTruth(
        mass=pay.mass, com=np.array(pay.com, dtype=float), inertia=np.array(pay.inertia, dtype=float),
        ee_frame=robot.ee_frame, joint=joint, ee_in_joint=np.array(frame.placement.homogeneous),
        parameters=payload_parameters(robot.model, robot.ee_frame_id, pay),
        pick_time=p.payload.pick_time, place_time=p.payload.place_time)
    law = p.mujoco.coulomb if p.engine == "mujoco" else "tanh"
    friction = FrictionTruth(np.array(p.viscous, dtype=float), np.array(p.coulomb, dtype=float),
                             float(p.coulomb_v_s or robot.spec.friction.v_s), law)
    s = cfg.sensing
    motor = p.elasticity.enabled and p.elasticity.encoder == "motor"
    sensing = SensingTruth(float(s.encoder_resolution), float(s.velocity_noise), float(s.velocity_cutoff),
                           bool(getattr(plant, "ideal_sensing", False)), motor, truth)
    actuators = ActuatorTruth(robot.tau_max.copy(), bool(p.saturation), float(p.actuation_delay),
                              round(p.actuation_delay * cfg.rate), np.array(p.actuator_lag, dtype=float))
    names = tuple(robot.model.names[j] for j in range(1, robot.model.njoints))
    return HostTruth(
        engine=p.engine, rate=cfg.rate, dt=cfg.dt, steps=cfg.steps(), substeps=p.substeps,
        q0=np.array(plant.q0, dtype=float), v0=np.array(plant.v0, dtype=float),  # type: ignore[attr-defined]
        gravity=np.array(robot.model.gravity.linear, dtype=float),
        armature=np.array(robot.model.armature, dtype=float), link_scale=np.array(p.link_scale, dtype=float),
        payload=payload, friction=friction, wrench=WrenchTruth(truth), sensing=sensing, actuators=actuators,
        elasticity=p.elasticity.model_dump() if p.elasticity.enabled else {}, joint_names=names, _truth=truth)
