"""MuJoCo as a second, independent plant engine (docs/design.md §9).

MuJoCo loads the robot's own URDF (visual and collision geometry dropped: the
plant has no contacts), with the truth of the config applied to its model:

* link scale: each body's mass and principal inertia × the scale of the joint it moves with;
* payload: a child body of the EE body with its mass, CoM (``ipos``, set explicitly)
  and full inertia about the CoM; a pick/place switches its mass and inertia on and off;
* armature (the robot TOML's reflected rotor inertia) as ``dof_armature``;
* viscous friction as joint ``damping``; Coulomb friction as MuJoCo's constraint-based
  ``frictionloss`` (``plant.mujoco.coulomb = "frictionloss"``, the default) or as the
  Pinocchio plant's ``f_c tanh(q̇/v_s)`` recomputed at every RK4 stage (``"tanh"``);
* the EE wrench ``d`` as ``xfrc_applied = −d`` on the (massless) EE body, whose CoM is the
  EE point, so MuJoCo applies it there through that stage's Jacobian: ``−J(q)ᵀ d``;
* no joint-limit constraints (the loop stops at a limit, like the Pinocchio plant).

The torque is held over the control period (ZOH) and integrated by RK4 with
``plant.substeps`` steps: MuJoCo's own RK4 (``mj_step``) with ``frictionloss``; with
``tanh`` the same RK4 tableau as the Pinocchio plant (:func:`rk4_tableau`) whose stage
accelerations are MuJoCo's ``qacc`` from ``mj_forward`` (``mj_step`` holds
``qfrc_applied`` over its four stages, so a velocity-dependent force would lag).
Sensing, the actuator chain and the wrench profile are the shared ones of
:mod:`darc_cli.plants.truth`: both engines see the same draws.
"""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pinocchio as pin

from darc_cli.config import RunConfig
from darc_cli.errors import DarcError
from darc_cli.plants.pinocchio import rk4_tableau
from darc_cli.plants.truth import (
    Actuators,
    Truth,
    TruthRows,
    payload_of,
    streamed_sensing,
)
from darc_cli.robot import Robot

__all__ = ["MujocoPlant", "mujoco_spec"]

_GEOMETRY = re.compile(r"<(visual|collision)\b.*?</\1\s*>|<(visual|collision)\b[^>]*/>", re.S)


def mujoco_spec(robot: Robot) -> mujoco.MjSpec:
    """The robot's URDF as a MuJoCo spec: geometry dropped, static links kept as bodies."""
    try:
        text = robot.urdf_path.read_text()
    except OSError as err:
        raise DarcError(f"MuJoCo cannot read the URDF {robot.urdf_path} ({err.strerror})", "check the path") from None
    text = _GEOMETRY.sub("", text)
    # fusestatic off: fixed links (the EE frame) stay bodies the payload and the wrench can attach to
    text = re.sub(r"</robot\s*>\s*$", '<mujoco><compiler fusestatic="false" discardvisual="true"/></mujoco></robot>',
                  text.rstrip())
    try:
        return mujoco.MjSpec.from_string(text)
    except Exception as err:  # MuJoCo raises ValueError with a multi-line message
        reason = " ".join(str(err).split())[:200]
        raise DarcError(f"MuJoCo cannot load the URDF {robot.urdf_path.name} ({reason})",
                        "use plant.engine = \"pinocchio\" (--plant pinocchio) or fix the URDF") from None


class MujocoPlant(TruthRows):
    """Truth plant on MuJoCo (implements :class:`~darc_cli.plants.protocol.Plant`); see the module text."""

    implementation = "mujoco"  # summary.json ``plant_implementation``

    def __init__(self, robot: Robot, cfg: RunConfig, q0: np.ndarray, v0: np.ndarray | None = None) -> None:
        self.robot = robot
        self.cfg = cfg
        steps = cfg.steps()
        spec = mujoco_spec(robot)
        names = [robot.model.names[j] for j in range(1, robot.model.njoints)]
        mj_names = [j.name for j in spec.joints]
        if mj_names != names:
            raise DarcError(f"MuJoCo reads the joints of {robot.urdf_path.name} as {mj_names}, Pinocchio as {names}",
                            "use plant.engine = \"pinocchio\" for this URDF")
        ee = spec.body(robot.ee_frame)
        if ee is None:
            raise DarcError(f"MuJoCo has no body '{robot.ee_frame}' in {robot.urdf_path.name} (the EE frame "
                            "must be a URDF link)", "use plant.engine = \"pinocchio\" or another --ee-frame")
        for joint in spec.joints:
            joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        payload = payload_of(cfg)
        self.truth = Truth(cfg, steps)
        self.has_payload = self.truth.any_attached()
        if self.has_payload:
            ee.add_body(name="darc_payload", pos=[0.0, 0.0, 0.0], ipos=list(payload.com), mass=payload.mass,
                        fullinertia=list(payload.inertia), explicitinertial=True)
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
        spec.option.timestep = cfg.dt / cfg.plant.substeps
        spec.option.gravity = np.asarray(robot.model.gravity.linear, dtype=float)
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        try:
            self.model = m = spec.compile()
        except Exception as err:
            reason = " ".join(str(err).split())[:200]
            raise DarcError(f"MuJoCo cannot compile {robot.urdf_path.name} with the plant's truth ({reason})",
                            "use plant.engine = \"pinocchio\", or fix the URDF or the payload inertia") from None
        self.data = mujoco.MjData(m)
        self.ee_body = m.body(robot.ee_frame).id
        self.tanh = cfg.plant.mujoco.coulomb == "tanh"
        self.viscous = np.array(cfg.plant.viscous, dtype=float)
        self.coulomb = np.array(cfg.plant.coulomb, dtype=float)
        # The regressor's Coulomb column is tanh(q̇_d/v_s) with the robot's v_s (docs/design.md §8): the same law
        # here keeps the truth in its span; another plant.coulomb_v_s puts it outside.
        self.v_s = cfg.plant.coulomb_v_s or robot.spec.friction.v_s
        self.inv_vs = 1.0 / self.v_s
        m.dof_armature[:] = robot.model.armature
        m.dof_damping[:] = self.viscous
        m.dof_frictionloss[:] = 0.0 if self.tanh else self.coulomb
        self._scale_links(np.array(cfg.plant.link_scale, dtype=float))
        if self.has_payload:
            self.payload_body = m.body("darc_payload").id
            self._payload_on = (float(m.body_mass[self.payload_body]), m.body_inertia[self.payload_body].copy())
            self._set_payload(bool(self.truth.window_at(0).attached[0]))
        if np.any(m.body_ipos[self.ee_body]) or m.body_mass[self.ee_body] > 0:
            raise DarcError(f"the EE link '{robot.ee_frame}' has its own inertia in {robot.urdf_path.name}: "
                            "MuJoCo would apply the EE wrench at its CoM, not at the EE point",
                            "use plant.engine = \"pinocchio\" for this robot")
        self.tau_max = robot.tau_max.copy()
        self.saturation = cfg.plant.saturation
        self.sensing = streamed_sensing(cfg.sensing, self.truth, cfg.dt)
        self.actuators = Actuators(self.tau_max, self.saturation, round(cfg.plant.actuation_delay * cfg.rate),
                                   np.array(cfg.plant.actuator_lag), cfg.dt)
        self.passthrough = not self.actuators.active
        self.ideal_sensing = (self.sensing.resolution == 0 and not self.sensing.noisy
                              and self.sensing.alpha is None)
        self.substeps = cfg.plant.substeps
        self.h = cfg.dt / cfg.plant.substeps
        self._stages, self._end = rk4_tableau(self.h, self.inv_vs)
        self._slots = np.zeros((6, 6))
        self.q0 = np.array(q0, dtype=float)
        self.v0 = np.zeros(6) if v0 is None else np.array(v0, dtype=float)
        self.reset()

    def _scale_links(self, link_scale: np.ndarray) -> None:
        """Each body's mass and inertia × the scale of the joint it is welded to (the payload is not a link)."""
        m = self.model
        for b in range(1, m.nbody):
            weld = int(m.body_weldid[b])
            if weld == 0 or m.body_jntnum[weld] == 0 or m.body(b).name == "darc_payload":
                continue
            scale = link_scale[int(m.jnt_dofadr[m.body_jntadr[weld]])]
            if scale != 1.0:
                m.body_mass[b] *= scale
                m.body_inertia[b] *= scale

    def _set_payload(self, on: bool) -> None:
        mass, inertia = self._payload_on
        self.model.body_mass[self.payload_body] = mass if on else 0.0
        self.model.body_inertia[self.payload_body] = inertia if on else 0.0
        self._loaded = on

    def reset(self) -> None:
        """Back to ``q0, v0``, MuJoCo's data cleared, empty actuator queues, a fresh velocity estimator."""
        mujoco.mj_resetData(self.model, self.data)
        if self.has_payload:
            self._set_payload(bool(self.truth.window_at(0).attached[0]))
        self.q, self.v = self.q0.copy(), self.v0.copy()
        self.actuators.reset()
        self.sensing.reset()

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True EE position and rotation from MuJoCo's kinematics of the current state."""
        d = self.data
        d.qpos[:] = self.q
        mujoco.mj_kinematics(self.model, d)
        return d.xpos[self.ee_body].copy(), d.xmat[self.ee_body].reshape(3, 3).copy()

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """The shared actuator chain: limits, then delay and lag when configured."""
        return self.actuators(tau)

    def measure(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders and velocity estimate report at step k (the state itself when ideal)."""
        if self.ideal_sensing:
            return self.q, self.v
        return self.sensing.measure(k, self.q, self.v)

    def step(self, k: int, tau: np.ndarray) -> None:
        """Advance one control period with ``tau`` and ``d[k]`` held (ZOH), ``substeps`` RK4 steps."""
        m, d = self.model, self.data
        i = k - self._w0
        if not 0 <= i < self._wn:  # the first step of a window (or a restart): its rows
            i = self.hold_window(k)
        if self.has_payload and bool(self._attached[i]) != self._loaded:
            self._set_payload(bool(self._attached[i]))
        d.xfrc_applied[self.ee_body] = -self._d[i] if self._wrench_on[i] else 0.0
        d.qpos[:] = self.q
        d.qvel[:] = self.v
        if not self.tanh:
            d.qfrc_applied[:] = tau
            for _ in range(self.substeps):
                mujoco.mj_step(m, d)
            self.q, self.v = d.qpos.copy(), d.qvel.copy()
            return
        self._step_tanh(tau)

    def _step_tanh(self, tau: np.ndarray) -> None:
        """RK4 of :func:`rk4_tableau`, each stage's acceleration MuJoCo's ``qacc`` with the tanh Coulomb
        force of that stage's velocity applied (viscous friction is MuJoCo's damping)."""
        m, d = self.model, self.data
        forward, dot, tanh = mujoco.mj_forward, np.dot, np.tanh
        slots, (c2, c3, c4), end, coulomb = self._slots, self._stages, self._end, self.coulomb
        slots[0], slots[1] = self.q, self.v
        q, v, v_over_vs = self.q, self.v, self.inv_vs * self.v
        for _ in range(self.substeps):
            for i, stage in ((2, c2), (3, c3), (4, c4), (5, None)):
                d.qpos[:], d.qvel[:] = q, v
                d.qfrc_applied[:] = tau - coulomb * tanh(v_over_vs)
                forward(m, d)
                slots[i] = d.qacc
                if stage is not None:
                    x = dot(stage, slots)
                    q, v, v_over_vs = x[0], x[1], x[2]
            x = dot(end, slots)
            slots[:2] = x
            q, v, v_over_vs = x[0], x[1], self.inv_vs * x[1]
        self.q, self.v = q, v

    def payload_parameters(self) -> np.ndarray:
        """The payload body's 10 inertial parameters as MuJoCo holds them, in the last joint's frame
        (Pinocchio's ordering: the ``payload`` θ of docs/design.md §2), at the current attachment."""
        if not self.has_payload:
            return np.zeros(10)
        m, d = self.model, mujoco.MjData(self.model)
        d.qpos[:] = self.q
        mujoco.mj_kinematics(m, d)
        b = self.payload_body
        last = int(m.jnt_bodyid[m.njnt - 1])
        R_w, p_w = d.xmat[last].reshape(3, 3), d.xpos[last]
        R_i = d.ximat[b].reshape(3, 3)
        I_world = R_i @ np.diag(m.body_inertia[b]) @ R_i.T
        com = R_w.T @ (d.xipos[b] - p_w)
        return pin.Inertia(float(m.body_mass[b]), com, R_w.T @ I_world @ R_w).toDynamicParameters()
