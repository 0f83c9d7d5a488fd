"""Controllers of docs/design.md §3: ``pd``, ``nonlinear``, ``computed-torque`` and ``darc``.

Each controller owns its nominal model and a private Pinocchio ``data``; it never
sees the plant. The interface is two calls:

* ``update(k, t, q, v) → ControlOutput`` — step ``k`` of the precomputed
  reference at time ``t`` with the measured joint state; the output's arrays are
  reused by the next call (copy what you keep). ``k`` is the run's global step: the
  controller holds one block of the reference (a :class:`~darc_cli.reference.ReferenceStream`'s,
  or all of a reference held whole) and fetches the block holding ``k`` when ``k`` leaves it
  (one range test per step; any order is correct, in order each block is fetched once).
* ``controller(t, q, v) → τ`` — the same for another simulator or a robot
  driver, with ``k`` taken from ``t`` by :meth:`Controller.sample`, which tolerates
  a host's floating-point clock (zero-order hold on the reference grid).

``reset()`` restores the initial state (``θ̂(0)``).

Every controller has the same θ̂ accessors: ``theta_hat`` (the estimate the next step uses),
``theta0`` (its start), ``theta_min`` / ``theta_max`` (its bounds), ``theta_names`` (=
``parameter_names``) and ``adapting``; a controller that estimates nothing has them empty, shape (0,).

All task-space controllers compute ``e``, ``ė``, ``s`` of Eqs. 2–3 from the
measured state the same way (:meth:`_TaskSpace._errors`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.config import ControllerConfig
from darc_cli.reference import DesiredTrajectory, HeldReference, ReferenceBlock, ReferenceStream
from darc_cli.robot import Robot
from darc_cli.robust import robust_gains
from darc_cli.taskspace import LWA, pose_error

__all__ = [
    "CONTROL_LAYOUT",
    "DARC",
    "PD",
    "ComputedTorque",
    "ControlOutput",
    "Controller",
    "build_controller",
    "control_views",
    "control_width",
]


#: One step's command and diagnostics, laid out in a single buffer so the loop stores a
#: step with one row copy (the trace keeps the same layout, see ``loop.Trace``).
CONTROL_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("tau", (6,)),  # commanded joint torque Jᵀ F
    ("F", (6,)),
    ("F_a", (6,)),  # model compensation
    ("F_s1", (6,)),  # linear + nonlinear feedback
    ("F_s2", (6,)),  # robust term
    ("e", (6,)),  # Eq. 2
    ("e_dot", (6,)),
    ("s", (6,)),  # Eq. 3
)  # then theta_hat (n_theta,)


def control_width(n_theta: int) -> int:
    return sum(int(np.prod(shape)) for _, shape in CONTROL_LAYOUT) + n_theta


def control_views(buffer: np.ndarray, n_theta: int) -> dict[str, np.ndarray]:
    """Named views into a control buffer: 1-D (one step) or 2-D (one row per step)."""
    lead = buffer.shape[:-1]
    views, start = {}, 0
    for name, shape in (*CONTROL_LAYOUT, ("theta_hat", (n_theta,))):
        size = int(np.prod(shape))
        views[name] = buffer[..., start : start + size].reshape(*lead, *shape)
        start += size
    return views


class ControlOutput:
    """One step's command and diagnostics (world frame, SI), views into ``buffer``. Reused between calls."""

    tau: np.ndarray
    F: np.ndarray
    F_a: np.ndarray
    F_s1: np.ndarray
    F_s2: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    s: np.ndarray
    theta_hat: np.ndarray

    def __init__(self, n_theta: int = 0) -> None:
        self.buffer = np.zeros(control_width(n_theta))
        for name, view in control_views(self.buffer, n_theta).items():
            setattr(self, name, view)


class Controller:
    """Base: reference bookkeeping and the ``(t, q, v) → τ`` adapter."""

    name = "controller"

    def __init__(self, robot: Robot, desired: DesiredTrajectory | ReferenceStream | HeldReference,
                 config: ControllerConfig) -> None:
        self.robot = robot
        self.model = pin.Model(robot.model)  # own nominal model: never the plant's
        self.data = self.model.createData()
        self.fid = robot.ee_frame_id
        #: the reference, by block (a reference given whole is one block)
        self.reference = HeldReference(desired) if isinstance(desired, DesiredTrajectory) else desired
        self.steps = self.reference.steps
        self.config = config
        self.dt = self.reference.dt
        self.out = ControlOutput()
        self._k0 = self._n = self._i = 0  # the block held: steps [_k0, _k0 + _n); _i the row of the last step
        self.K = np.array(config.K)
        self.Lambda = np.array(config.Lambda)
        #: the estimated parameters θ̂, their start, bounds and names: the same on every controller,
        #: empty (shape (0,)) on one that estimates nothing (PD, computed torque)
        self.parameter_names: tuple[str, ...] = ()
        self.theta_min = self.theta_max = np.zeros(0)
        self.theta0 = np.zeros(0)
        self.theta_hat = np.zeros(0)
        #: whether θ̂ moves during a run (DARC with Γ ≠ 0; ``nonlinear`` holds it at θ0)
        self.adapting = False
        self._held: tuple[int, np.ndarray] | None = None  # (sample, τ) held by __call__ over its period
        # The same kinematics compiled (FK, J, pose error, J̇q̇ in one call each, darc_cli/native.py);
        # the Python below is the reference it is tested against.
        ext = native.module()
        self._kin = None if ext is None else ext.Kinematics(self.model.saveToString(), self.fid)
        self._J = np.zeros((6, self.model.nv))
        self._bound: ControlOutput | None = None  # the outputs the compiled kinematics write into
        self._use(self.reference.block_at(0))

    @property
    def theta_names(self) -> tuple[str, ...]:
        """The names of θ̂'s entries (:attr:`parameter_names`), ``()`` when nothing is estimated."""
        return self.parameter_names

    @property
    def desired(self) -> DesiredTrajectory:
        """The whole reference, materialized on first access (a run reads it block by block)."""
        return self.reference.whole()

    def _fetch(self, k: int) -> int:
        """Hold the block of step ``k`` (raises :class:`~darc_cli.reference.ReferenceInfeasible` where the
        stream cannot compute it); returns ``k``'s row in it."""
        block = self.reference.block_at(k)
        self._use(block)
        return k - block.k0

    def _use(self, block: ReferenceBlock) -> None:
        """Point the per-step rows at ``block`` (subclasses add theirs); the arrays stay referenced
        here while the compiled kinematics hold their pointers."""
        rows = block.rows
        self._block = block
        self._k0, self._n = block.k0, rows.steps
        self._p_d, self._R_d, self._xd_dot = rows.p_d, rows.R_d, rows.xd_dot
        self._bound = None  # rebind the compiled kinematics to these rows

    def _solve(self, J: np.ndarray, b: np.ndarray, out: np.ndarray, transpose: bool = False) -> np.ndarray:
        """``J⁻¹ b`` (``J⁻ᵀ b`` with ``transpose``) into ``out``, ``J`` the one :meth:`_errors` just returned."""
        if self._kin is not None:  # LU of that same J, compiled
            (self._kin.solve_transpose if transpose else self._kin.solve)(b, out)
        else:
            out[:] = np.linalg.solve(J.T if transpose else J, b)
        return out

    def reset(self) -> None:
        """Back to the initial state (subclasses with state extend this)."""
        self._held = None

    def update(self, k: int, t: float, q: np.ndarray, v: np.ndarray) -> ControlOutput:
        raise NotImplementedError

    #: |t/dt − k| below this is sample k: far above a float clock's drift (≈ 1e-6 after a minute of
    #: 0.1 ms steps), far below a host step (dt/4 puts points at 0.25 and 0.75 of a period)
    CLOCK_TOLERANCE = 1e-3

    def sample(self, t: float) -> int:
        """The reference sample a host simulator's time ``t`` stands for (docs/design.md §9).

        A host's clock is a float sum of its steps (MuJoCo's ``d.time``): after thousands of
        steps of ``dt/4`` it is off the grid by many ulps, either way, and ``floor(t/dt)`` falls
        one sample short whenever it lands just below a grid point. So ``t`` within
        :attr:`CLOCK_TOLERANCE` periods of a grid point ``k·dt`` is sample ``k`` (round); anywhere
        else it is the last sample before ``t`` (floor: the zero-order hold a sampled controller
        applies between its ticks). Clamped to the reference's samples. A tolerance as wide as a
        quarter period would be wrong for a host stepping at ``dt/4``: ``0.75·dt`` past sample k
        plus a few ulps would round to ``k + 1``.
        """
        x = t / self.dt
        k = round(x)
        if abs(x - k) >= self.CLOCK_TOLERANCE:
            k = int(np.floor(x))
        return min(max(int(k), 0), self.steps - 1)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``τ`` for time ``t`` at reference sample :meth:`sample` ``(t)`` (a copy: safe to keep).

        A sampled controller: the first call that lands on a sample computes τ (and, for DARC, adapts
        θ̂ once); later calls within the same sample — a host stepping at dt/4 — get the held τ, the
        zero-order hold of a real control period, so the adaptation rate does not depend on the host's step.
        """
        k = self.sample(t)
        if self._held is None or self._held[0] != k:
            self._held = (k, self.update(k, t, q, v).tau.copy())
        return self._held[1].copy()

    def _errors(self, k: int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Eqs. 2–3 into ``out.e``, ``out.e_dot``, ``out.s`` from the measured state at global step ``k``
        (its row of the block held is left in ``_i`` for the subclass); returns J(q)."""
        i = k - self._k0
        if not 0 <= i < self._n:  # the first step of a block (or a host restarting at t = 0)
            i = self._fetch(k)
        self._i = i
        model, data, out = self.model, self.data, self.out
        if self._kin is not None:
            if self._bound is not out:  # a new block, or subclasses replaced self.out: bind the one in use
                self._kin.bind(self._p_d, self._R_d, self._xd_dot, self.Lambda, out.e, out.e_dot, out.s, self._J)
                self._bound = out
            self._kin.errors_at(i, q, v)
            return self._J
        pin.computeJointJacobians(model, data, q)
        oMf = pin.updateFramePlacement(model, data, self.fid)
        J = pin.getFrameJacobian(model, data, self.fid, LWA)
        pose_error(self._p_d[i], self._R_d[i], oMf.translation, oMf.rotation, out=out.e)
        np.subtract(self._xd_dot[i], np.dot(J, v), out=out.e_dot)
        np.multiply(self.Lambda, out.e, out=out.s)
        out.s += out.e_dot
        return J


class DARC(Controller):
    """Direct adaptive robust control (docs/design.md §3)::

        F    = F_a + F_s1 + F_s2
        F_a  = F_nom,d + Y_d θ̂                  from the desired trajectory only
        F_s1 = K s + k_e ‖e‖² s
        F_s2 = diag(h²/4ε) s                     per-axis robust term, see robust_gains()
        θ̂̇   = Proj_θ̂(Γ Y_dᵀ s)                  discontinuous projection
        τ    = J(q)ᵀ F

    Discrete time: θ̂ used at step k is the one from step k−1 (F uses θ̂_k, then
    θ̂_{k+1} = clamp(θ̂_k + dt Γ Y_d,kᵀ s_k, θ_min, θ_max)). For a component at a bound
    the clamp is exactly the projection (zero rate when pushing outward), so θ̂
    never leaves the bounds. ``Γ = 0`` is the ``nonlinear`` controller.
    """

    name = "darc"

    def __init__(self, robot: Robot, desired: DesiredTrajectory | ReferenceStream | HeldReference,
                 config: ControllerConfig) -> None:
        # what _use needs for the robust gains, before the base class holds the first block
        self._box = (np.array(config.theta_min, dtype=float), np.array(config.theta_max, dtype=float))
        self._delta_d, self._epsilon = np.array(config.delta_d), np.array(config.epsilon)
        super().__init__(robot, desired, config)
        self.theta_min, self.theta_max = self._box
        self.parameter_names = tuple(self.reference.parameter_names)
        self.theta0 = np.array(config.theta_nominal, dtype=float)
        self.gamma_dt = np.array(config.gamma, dtype=float) * self.dt
        self.adapting = bool(np.any(self.gamma_dt > 0))
        self.k_e = float(config.k_e)
        self.out = ControlOutput(self.theta0.size)
        self.reset()

    def _use(self, block: ReferenceBlock) -> None:
        super()._use(block)
        rows = block.rows
        self.Y_d, self.F_nom_d = rows.Y_d, rows.F_nom_d  # shared, read-only: no per-controller copy
        # per block: each row's gain depends on that row alone (tests/test_window.py: the same bits)
        self.k_s2, _ = robust_gains(rows.Y_d, *self._box, self._delta_d, self._epsilon)

    def reset(self) -> None:
        super().reset()
        self.theta_hat = self.theta0.copy()
        self.out.theta_hat[:] = self.theta_hat

    def update(self, k: int, t: float, q: np.ndarray, v: np.ndarray) -> ControlOutput:
        out = self.out
        J = self._errors(k, q, v)
        i = self._i
        s, e = out.s, out.e
        Y = self.Y_d[i]
        out.theta_hat[:] = self.theta_hat
        np.dot(Y, self.theta_hat, out=out.F_a)
        out.F_a += self.F_nom_d[i]
        np.multiply(self.K + self.k_e * np.dot(e, e), s, out=out.F_s1)
        np.multiply(self.k_s2[i], s, out=out.F_s2)
        np.add(out.F_a, out.F_s1, out=out.F)
        out.F += out.F_s2
        np.dot(out.F, J, out=out.tau)  # Jᵀ F
        if self.adapting:
            theta = self.theta_hat + self.gamma_dt * np.dot(s, Y)  # Y_dᵀ s
            # clamp = projection: np.minimum/np.maximum, as np.clip costs 3× more on 22 numbers
            np.minimum(np.maximum(theta, self.theta_min, out=theta), self.theta_max, out=self.theta_hat)
        return out


class PD(Controller):
    """``F = K_p e + K_d ė (+ G_x(q))`` with ``K_p = KΛ``, ``K_d = K`` (docs/design.md §3).

    ``τ = Jᵀ(K_p e + K_d ė) + g(q)``: ``Jᵀ G_x = Jᵀ J⁻ᵀ g = g``, so gravity
    compensation is added in joint space, exactly and without a solve.
    ``F_a`` reports ``G_x``; ``F_s1`` the PD force.
    """

    name = "pd"

    def __init__(self, robot: Robot, desired: DesiredTrajectory | ReferenceStream | HeldReference,
                 config: ControllerConfig) -> None:
        super().__init__(robot, desired, config)
        self.Kp = self.K * self.Lambda
        self.Kd = self.K
        self.gravity = bool(config.gravity_compensation)

    def update(self, k: int, t: float, q: np.ndarray, v: np.ndarray) -> ControlOutput:
        out = self.out
        J = self._errors(k, q, v)
        out.F_s1[:] = self.Kp * out.e + self.Kd * out.e_dot
        np.dot(J.T, out.F_s1, out=out.tau)
        if self.gravity:
            g = pin.computeGeneralizedGravity(self.model, self.data, q)
            out.tau += g
            self._solve(J, g, out.F_a, transpose=True)  # G_x = J⁻ᵀ g
        out.F[:] = out.F_a + out.F_s1
        return out


class ComputedTorque(Controller):
    """Feedback linearization on the measured state with the nominal model (docs/design.md §3)::

        τ = M(q) J⁻¹(ẍ_d + K_d ė + K_p e − J̇ q̇) + C(q, q̇) q̇ + g(q)  =  rnea(q, q̇, q̈*)

    ``F = J⁻ᵀ τ`` is reported as ``F_a`` (it is all model-based). Its gains are
    ``ct_Kp``, ``ct_Kd`` (1/s², 1/s), not DARC's ``K`` (N·s/m): after feedback
    linearization the error obeys ``ë + K_d ė + K_p e = 0``, where a force gain has no
    meaning. The robot defaults ``K_p = Λ²``, ``K_d = 2Λ`` put a double pole at ``−Λ``,
    the bandwidth of DARC's sliding surface ``s = ė + Λe``: the comparison stays fair.
    """

    name = "computed-torque"

    def __init__(self, robot: Robot, desired: DesiredTrajectory | ReferenceStream | HeldReference,
                 config: ControllerConfig) -> None:
        super().__init__(robot, desired, config)
        self.Kp = np.array(config.ct_Kp)
        self.Kd = np.array(config.ct_Kd)
        self._zero = np.zeros(self.model.nv)
        self._jdqd, self._a = np.zeros(6), np.zeros(self.model.nv)

    def _use(self, block: ReferenceBlock) -> None:
        super()._use(block)
        # The torque is held over [t_k, t_k+dt): feed the interval's mean reference acceleration
        # (as Y_d and F_nom,d are taken at the hold midpoint, see reference.model_terms); the block's
        # last row takes the next block's first (the row itself at the run's end).
        a = block.rows.xd_ddot
        self._mid = 0.5 * (a + np.vstack((a[1:], block.xd_ddot_next[None])))

    @property
    def xd_ddot_mid(self) -> np.ndarray:
        """(steps, 6) the hold-interval mean ``ẍ_d`` of every step (whole, for tests and analysis)."""
        a = self.desired.xd_ddot
        return 0.5 * (a + np.vstack((a[1:], a[-1:])))  # type: ignore[no-any-return]

    def update(self, k: int, t: float, q: np.ndarray, v: np.ndarray) -> ControlOutput:
        out = self.out
        J = self._errors(k, q, v)
        jdqd = self.jdot_qdot(q, v)
        x_ddot = self._mid[self._i] + self.Kd * out.e_dot + self.Kp * out.e - jdqd
        a = self._solve(J, x_ddot, self._a)
        out.tau[:] = pin.rnea(self.model, self.data, q, v, a)
        self._solve(J, out.tau, out.F, transpose=True)
        out.F_a[:] = out.F
        return out


    def jdot_qdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``J̇ q̇``: the EE classical acceleration at zero joint acceleration."""
        if self._kin is not None:
            self._kin.jdot_qdot(q, v, self._jdqd)
            return self._jdqd
        pin.forwardKinematics(self.model, self.data, q, v, self._zero)
        return pin.getFrameClassicalAcceleration(self.model, self.data, self.fid, LWA).vector


def build_controller(robot: Robot, desired: DesiredTrajectory | ReferenceStream | HeldReference,
                     config: ControllerConfig) -> Controller:
    """The controller named by ``config.kind``; ``nonlinear`` is DARC with Γ = 0."""
    if config.kind == "darc":
        return DARC(robot, desired, config)
    if config.kind == "nonlinear":
        ctrl = DARC(robot, desired, config.model_copy(update={"gamma": tuple(0.0 for _ in config.gamma or ())}))
        ctrl.name = "nonlinear"
        return ctrl
    if config.kind == "pd":
        return PD(robot, desired, config)
    return ComputedTorque(robot, desired, config)
