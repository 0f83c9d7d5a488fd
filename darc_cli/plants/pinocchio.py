"""The Pinocchio truth plant: the reference engine (docs/design.md §4, §9).

The plant builds its *own* model from a copy of the nominal one — link
inertial parameters scaled, payload attached — and never sees the controller.
Dynamics (joint space, equivalent to Eq. 1 with ``d`` the EE wrench)::

    M(q) q̈ + C(q, q̇) q̇ + g(q) + τ_f(q̇) + J(q)ᵀ d = τ_applied

integrated by classic RK4 (:func:`rk4_tableau`) with ``substeps`` steps per
control period, the torque held (zero-order hold). darc's robots have nq = nv,
where the configuration manifold is a vector space (``pin.integrate`` is addition).
The disturbance is sampled at the control rate and held over the period too.

Unmodelled dynamics (docs/design.md §9, each off by default): the actuator chain of
:class:`~darc_cli.plants.truth.Actuators` (delay, lag), the velocity estimator of
:class:`~darc_cli.plants.truth.Sensing`, and joint elasticity (:meth:`PinocchioPlant._step_elastic`).
With all of them off the step is the rigid one above, unchanged.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from darc_cli.config import RunConfig
from darc_cli.plants.truth import (
    Actuators,
    Sensing,
    Truth,
    TruthRows,
    disturbance_profile,
    payload_of,
    sensing,
    streamed_sensing,
    true_parameters,
)
from darc_cli.robot import Robot
from darc_cli.taskspace import LWA, attach_payload

__all__ = ["PinocchioPlant", "Sensing", "disturbance_profile", "rk4_tableau", "sensing", "true_parameters"]


def _scaled_model(robot: Robot, link_scale: tuple[float, ...]) -> pin.Model:
    model = pin.Model(robot.model)
    for j in range(1, model.njoints):
        scale = link_scale[model.joints[j].idx_v]
        if scale != 1.0:
            # Scaling all 10 parameters of a body keeps it physically consistent (same COM).
            model.inertias[j] = pin.Inertia.FromDynamicParameters(model.inertias[j].toDynamicParameters() * scale)
    return model


class PinocchioPlant(TruthRows):
    """Truth model + RK4 integrator (implements :class:`~darc_cli.plants.protocol.Plant`).

    State ``(q, v)`` (the link side); ``step`` advances one control period. Public parts of
    the truth: ``q0, v0`` (initial state), ``d`` (the EE wrench per step), ``sensing`` (the
    sensor model), ``tau_max`` and ``saturation`` (the actuator limits), ``actuators``
    (saturation, delay and lag), ``truth`` (the profiles by window: :class:`~darc_cli.plants.truth.Truth`;
    the step reads its rows a window at a time, see :class:`~darc_cli.plants.truth.TruthRows`).
    """

    #: which implementation steps it (summary.json ``plant_implementation``; the compiled subclass says "native")
    implementation = "python"

    def __init__(self, robot: Robot, cfg: RunConfig, q0: np.ndarray, v0: np.ndarray | None = None) -> None:
        self.robot = robot
        self.cfg = cfg
        steps = cfg.steps()
        base = _scaled_model(robot, cfg.plant.link_scale)
        payload = payload_of(cfg)
        self.model_empty = base
        self.model_loaded = attach_payload(base, robot.ee_frame_id, payload)
        self.truth = Truth(cfg, steps)
        self.data_empty = self.model_empty.createData()
        self.datas_empty = [self.model_empty.createData() for _ in range(4)]
        self.datas_loaded = [self.model_loaded.createData() for _ in range(4)]
        self.fid = robot.ee_frame_id
        self.viscous = np.array(cfg.plant.viscous, dtype=float)
        self.coulomb = np.array(cfg.plant.coulomb, dtype=float)
        # The regressor's Coulomb column is tanh(q̇_d/v_s) with the robot's v_s (docs/design.md §8): the same law
        # here keeps the truth in its span; another plant.coulomb_v_s puts it outside.
        self.v_s = cfg.plant.coulomb_v_s or robot.spec.friction.v_s
        self.inv_vs = 1.0 / self.v_s
        self.has_friction = bool(np.any(self.viscous) or np.any(self.coulomb))
        self.tau_max = robot.tau_max.copy()
        self.saturation = cfg.plant.saturation
        self.sensing = streamed_sensing(cfg.sensing, self.truth, cfg.dt)
        self.actuators = Actuators(self.tau_max, self.saturation, round(cfg.plant.actuation_delay * cfg.rate),
                                   np.array(cfg.plant.actuator_lag), cfg.dt)
        self.h = cfg.dt / cfg.plant.substeps
        self.substeps = cfg.plant.substeps
        self._stages, self._end = rk4_tableau(self.h, self.inv_vs)
        self._slots = np.zeros((6, 6))
        self.q0 = np.array(q0, dtype=float)
        self.v0 = np.zeros(6) if v0 is None else np.array(v0, dtype=float)
        el = cfg.plant.elasticity
        self.elastic = el.enabled
        self.motor_encoder = el.enabled and el.encoder == "motor"
        #: exact encoders, noiseless velocity: the measured state is the state itself
        self.ideal_sensing = (self.sensing.resolution == 0 and not self.sensing.noisy
                              and self.sensing.alpha is None and not self.motor_encoder)
        # The features bind their own methods, so with all of them off the hot path is the rigid one.
        self.passthrough = not self.actuators.active
        if not self.passthrough:
            self.saturate = self.actuators  # type: ignore[method-assign]
        if self.elastic:
            self._setup_elastic(robot, el.stiffness, el.damping)  # type: ignore[arg-type]
            self.step = self._step_elastic  # type: ignore[method-assign]
        #: the loop may store the readings a block at a time (:meth:`measured_rows`): link-side encoders and
        #: an unfiltered velocity, whose reading of a step depends on that step's true rows alone
        self.readings_in_bulk = not self.ideal_sensing and not self.motor_encoder and self.sensing.alpha is None
        if self.motor_encoder:
            self.measure = self._measure_motor  # type: ignore[method-assign]
        elif not self.ideal_sensing and self.sensing.compiled_measure is not None:
            self._compiled_measure = self.sensing.compiled_measure
            self.measure = self._measure_compiled  # type: ignore[method-assign]
        TruthRows.hold_window(self, 0)  # hold the first window's rows (the compiled subclass builds its step after)
        self.reset()

    def reset(self) -> None:
        """Back to ``q0, v0`` with empty actuator queues and a fresh velocity estimator (the noise and
        wrench are drawn once, up front: a second run sees the same draws)."""
        self.q, self.v = self.q0.copy(), self.v0.copy()
        self.actuators.reset()
        self.sensing.reset()
        if self.elastic:
            self.theta, self.omega = self._motor_rest(), self.v0.copy()

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True EE position and rotation (kinematics do not depend on the payload)."""
        pin.framesForwardKinematics(self.model_empty, self.data_empty, self.q)
        oMf = self.data_empty.oMf[self.fid]
        return oMf.translation, oMf.rotation

    def ee_poses(self, q: np.ndarray, p: np.ndarray, R: np.ndarray) -> None:
        """:meth:`ee_pose` of every row of ``q`` (n, 6), written into ``p`` (n, 3) and ``R`` (n, 3, 3): the loop
        fills a block's measured-sensing poses at once from the true rows it stored (kinematics depend on ``q``
        alone, so a row's pose is the one ``ee_pose`` gave at that step)."""
        model, data, fid = self.model_empty, self.data_empty, self.fid
        for k in range(len(q)):
            pin.framesForwardKinematics(model, data, q[k])
            oMf = data.oMf[fid]
            p[k], R[k] = oMf.translation, oMf.rotation

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """Actuator limits: ``(applied τ, whether any joint saturated)`` (with a delay or lag configured,
        :class:`~darc_cli.plants.truth.Actuators` takes this method's place)."""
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

    def measured_rows(self, k0: int, q: np.ndarray, v: np.ndarray, q_out: np.ndarray, v_out: np.ndarray) -> None:
        """What :meth:`measure` gave at steps ``k0, k0 + 1, …`` for the true rows ``q, v``, written into ``q_out,
        v_out`` (the same bits; only where :attr:`readings_in_bulk`)."""
        got = self.sensing.readings(k0, q, v) if self.readings_in_bulk else None
        if got is None:
            raise ValueError("this plant's readings are not a function of each step's own rows")
        q_out[...], v_out[...] = got

    def _measure_compiled(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`measure` with the sensor model's compiled reading called directly (one Python frame less
        per step); a step outside its noise window goes through ``sensing.measure``, which fetches it."""
        x = self._compiled_measure(k, self.q, self.v)
        if x is None:
            return self.sensing.measure(k, self.q, self.v)
        return x[0], x[1]

    def step(self, k: int, tau: np.ndarray) -> None:
        """Advance one control period with ``tau`` held; the disturbance ``d[k]`` held too.

        Classic RK4 on ``x = (q, q̇)``, written for a second-order system: every stage's
        ``(q_i, q̇_i, q̇_i / v_s)`` and the step's end are linear in the slots
        ``[q, q̇, a₁, a₂, a₃, a₄]`` (:func:`rk4_tableau`), so each is one small matrix
        product instead of a dozen vector operations. darc's robots have nq = nv
        (checked on load), where ``pin.integrate(q, dv)`` is ``q + dv`` (tested), so the
        manifold step is this linear combination. One Pinocchio ``data`` per stage.
        """
        i = k - self._w0
        if not 0 <= i < self._wn:  # the first step of a window (or a restart): its rows
            i = self.hold_window(k)
        if self._attached[i]:
            model, datas = self.model_loaded, self.datas_loaded
        else:
            model, datas = self.model_empty, self.datas_empty
        aba, dot, force = pin.aba, np.dot, self.joint_force
        d1, d2, d3, d4 = datas
        slots, (c2, c3, c4), end = self._slots, self._stages, self._end
        q, v = self.q, self.v
        slots[0], slots[1] = q, v
        for _ in range(self.substeps):
            slots[2] = aba(model, d1, q, v, force(model, d1, i, tau, q, v, self.inv_vs * v))
            x = dot(c2, slots)
            slots[3] = aba(model, d2, x[0], x[1], force(model, d2, i, tau, x[0], x[1], x[2]))
            x = dot(c3, slots)
            slots[4] = aba(model, d3, x[0], x[1], force(model, d3, i, tau, x[0], x[1], x[2]))
            x = dot(c4, slots)
            slots[5] = aba(model, d4, x[0], x[1], force(model, d4, i, tau, x[0], x[1], x[2]))
            x = dot(end, slots)
            slots[:2] = x
            q, v = x[0], x[1]
        self.q, self.v = q, v  # rows of a fresh array: earlier measurements stay untouched

    def joint_force(self, model: pin.Model, data: pin.Data, i: int, tau: np.ndarray, q: np.ndarray,
                    v: np.ndarray, v_over_vs: np.ndarray) -> np.ndarray:
        """``τ − τ_f(q̇) − J(q)ᵀ d[k]``: what ABA integrates at each stage (docs/design.md §4), with only
        the terms this plant has at step ``k`` (row ``i`` of the window held)."""
        u = tau
        if self.has_friction:
            u = u - self.viscous * v - self.coulomb * np.tanh(v_over_vs)
        if self._wrench_on[i]:
            u = u - np.dot(self._d[i], pin.computeFrameJacobian(model, data, q, self.fid, LWA))
        return u


    # --- joint elasticity (docs/design.md §9) -------------------------------------------------------
    def _setup_elastic(self, robot: Robot, stiffness: tuple[float, ...], damping: tuple[float, ...]) -> None:
        """Each joint a motor of inertia ``B`` (the robot's armature, taken out of the link model) and
        the link, coupled by a spring ``K`` and damper ``D``; friction acts on the motor::

            M_L(q) q̈ + C q̇ + g + Jᵀ d = K (θ − q) + D (θ̇ − q̇)
            B θ̈ + τ_f(θ̇) + K (θ − q) + D (θ̇ − q̇) = τ

        As ``K → ∞`` this is the rigid plant ``(M_L + B) q̈ + … + τ_f = τ``."""
        self.B = np.array(robot.spec.armature, dtype=float)
        self.K_el = np.array(stiffness, dtype=float)
        self.D_el = np.array(damping, dtype=float)
        for model in (self.model_empty, self.model_loaded):
            model.armature = np.zeros(model.nv)  # the rotor inertia is the motor's, not the link's

    def _motor_rest(self) -> np.ndarray:
        """Motor positions holding the link still at ``q0`` against gravity (the springs pre-loaded by g(q0))."""
        model = self.model_loaded if self.truth.window_at(0).attached[0] else self.model_empty
        g = pin.computeGeneralizedGravity(model, model.createData(), self.q0)
        return self.q0 + g / self.K_el

    def _elastic_rates(self, model: pin.Model, data: pin.Data, k: int, tau: np.ndarray, q: np.ndarray,
                       v: np.ndarray, th: np.ndarray, om: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        spring = self.K_el * (th - q) + self.D_el * (om - v)
        u = spring
        if self._wrench_on[k]:  # k: the row of the window held
            u = u - np.dot(self._d[k], pin.computeFrameJacobian(model, data, q, self.fid, LWA))
        a_link = pin.aba(model, data, q, v, u).copy()
        friction = self.viscous * om + self.coulomb * np.tanh(self.inv_vs * om) if self.has_friction else 0.0
        a_motor = (tau - friction - spring) / self.B
        return a_link, a_motor

    def _step_elastic(self, k: int, tau: np.ndarray) -> None:
        """Classic RK4 on ``(q, q̇, θ, θ̇)`` with ``tau`` and ``d[k]`` held (the elastic plant above)."""
        i = k - self._w0
        if not 0 <= i < self._wn:
            i = self.hold_window(k)
        model, data = (self.model_loaded, self.datas_loaded[0]) if self._attached[i] else \
            (self.model_empty, self.datas_empty[0])
        q, v, th, om, h = self.q, self.v, self.theta, self.omega, self.h
        f = self._elastic_rates
        for _ in range(self.substeps):
            a1, b1 = f(model, data, i, tau, q, v, th, om)
            q2, v2, th2, om2 = q + h / 2 * v, v + h / 2 * a1, th + h / 2 * om, om + h / 2 * b1
            a2, b2 = f(model, data, i, tau, q2, v2, th2, om2)
            q3, v3, th3, om3 = q + h / 2 * v2, v + h / 2 * a2, th + h / 2 * om2, om + h / 2 * b2
            a3, b3 = f(model, data, i, tau, q3, v3, th3, om3)
            q4, v4, th4, om4 = q + h * v3, v + h * a3, th + h * om3, om + h * b3
            a4, b4 = f(model, data, i, tau, q4, v4, th4, om4)
            q, v = q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            th, om = th + h / 6 * (om + 2 * om2 + 2 * om3 + om4), om + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        self.q, self.v, self.theta, self.omega = q, v, th, om

    def _measure_motor(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Motor-side encoders: the controller sees ``(θ, θ̇)`` through the same sensor model."""
        return self.sensing.measure(k, self.theta, self.omega)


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
