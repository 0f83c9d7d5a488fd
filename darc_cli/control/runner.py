"""The controller a loop or a host simulator drives: one law, its reference and the shared kinematics.

Two calls (docs/controllers.md):

* ``update(k, t, q, v) → ControlOutput`` — step ``k`` of the precomputed reference at time ``t``
  with the measured joint state; the output's arrays are reused by the next call (copy what you
  keep). The runner holds one block of the reference and fetches the block holding ``k`` when
  ``k`` leaves it (one range test per step; any order is correct).
* ``controller(t, q, v) → τ`` — the same for another simulator or a robot driver, ``k`` taken from
  ``t`` by :meth:`Controller.sample` (zero-order hold on the reference grid).

Every step it computes Eqs. 2–3 from the measured state once (compiled when the extension is
built; the Python below is the reference it is tested against) and hands them to the law.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.control.interface import ControlLaw, ControllerError, ControlOutput, LawContext, Step
from darc_cli.errors import DarcError
from darc_cli.reference import DesiredTrajectory, HeldReference, ReferenceBlock, ReferenceStream
from darc_cli.robot import Robot
from darc_cli.taskspace import LWA, pose_error

__all__ = ["Controller", "Reference"]

Reference = DesiredTrajectory | ReferenceStream | HeldReference


class Controller:
    """A law driven on a reference: block bookkeeping, Eqs. 2–3, the ``(t, q, v) → τ`` adapter."""

    def __init__(self, robot: Robot, desired: Reference, config: object, law_class: type[ControlLaw],
                 params: object, name: str | None = None) -> None:
        self.robot = robot
        self.model = pin.Model(robot.model)  # own nominal model: never the plant's
        self.data = self.model.createData()
        self.fid = robot.ee_frame_id
        #: the reference, by block (a reference given whole is one block)
        self.reference = HeldReference(desired) if isinstance(desired, DesiredTrajectory) else desired
        self.steps = self.reference.steps
        self.config = config
        self.dt = self.reference.dt
        self.Lambda = np.array(config.Lambda)  # type: ignore[attr-defined]
        self._k0 = self._n = self._i = 0  # the block held: steps [_k0, _k0 + _n); _i the row of the last step
        self._held: tuple[int, np.ndarray] | None = None  # (sample, τ) held by __call__ over its period
        ext = native.module()
        self._kin = None if ext is None else ext.Kinematics(self.model.saveToString(), self.fid)
        self._J = np.zeros((6, self.model.nv))
        self._bound: ControlOutput | None = None  # the outputs the compiled kinematics write into
        self.context = LawContext(robot=robot, model=self.model, data=self.data, frame_id=self.fid, dt=self.dt,
                                  parameter_set=self.reference.parameter_set,
                                  parameter_names=tuple(self.reference.parameter_names), config=config,
                                  kinematics=self._kin)
        self.name = name or law_class.name
        self._checked = law_class.checked
        try:
            self.law = law = law_class(self.context, params)  # type: ignore[arg-type]
            self.out = ControlOutput(len(law.theta_names))
            self.step = Step(self.context, self.out, self._J)
            self._use(self.reference.block_at(0))
            self.reset()
        except Exception as err:
            if not self._checked or isinstance(err, DarcError):
                raise
            # a plugin's own code failing before the first step: refused like a plugin that cannot be loaded
            from darc_cli.control.registry import PluginError

            cause = err.__cause__ if isinstance(err, ControllerError) and err.__cause__ is not None else err
            raise PluginError(f"controller '{self.name}' failed to start: {type(cause).__name__}: {cause}",
                              "fix the plugin's __init__, reset() or use_block()") from None

    # the law's θ̂, under the names every consumer reads
    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.law.theta_names

    @property
    def theta_names(self) -> tuple[str, ...]:
        return self.law.theta_names

    @property
    def theta_hat(self) -> np.ndarray:
        return self.law.theta_hat

    @property
    def theta0(self) -> np.ndarray:
        return self.law.theta0

    @property
    def theta_min(self) -> np.ndarray:
        return self.law.theta_min

    @property
    def theta_max(self) -> np.ndarray:
        return self.law.theta_max

    @property
    def adapting(self) -> bool:
        return self.law.adapting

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
        """Point the per-step rows at ``block``; the arrays stay referenced here while the compiled
        kinematics hold their pointers."""
        rows = block.rows
        self._block = block
        self._k0, self._n = block.k0, rows.steps
        self._p_d, self._R_d, self._xd_dot = rows.p_d, rows.R_d, rows.xd_dot
        self._bound = None  # rebind the compiled kinematics to these rows
        self.step.block, self.step.rows = block, rows
        self._plugin_call("use_block", self.law.use_block, block)

    def reset(self) -> None:
        """Back to the initial state (the law's ``θ̂(0)``)."""
        self._held = None
        self._plugin_call("reset", self.law.reset)
        self.out.theta_hat[:] = self.law.theta_hat

    def _plugin_call(self, what: str, method: Any, *args: Any) -> None:
        """A law's ``method`` (not ``compute``); a plugin's exception becomes :class:`ControllerError`."""
        if not self._checked:
            method(*args)
            return
        try:
            method(*args)
        except Exception as err:
            raise ControllerError(f"controller '{self.name}' raised {type(err).__name__} in {what}(): {err}") from err

    def update(self, k: int, t: float, q: np.ndarray, v: np.ndarray) -> ControlOutput:
        out, step, law = self.out, self.step, self.law
        step.J = self.errors(k, q, v)
        step.k, step.t, step.i, step.q, step.v = k, t, self._i, q, v
        if out.theta_hat.size:
            out.theta_hat[:] = law.theta_hat
        if not self._checked:
            law.compute(step, out)
            return out
        try:
            tau = law.compute(step, out)
        except (Exception, SystemExit) as err:  # a plugin's own failure (even sys.exit): the run stops here
            raise ControllerError(f"controller '{self.name}' raised {type(err).__name__} at t = {t:.3f} s: "
                                   f"{err}") from err
        if tau is not None:
            if np.shape(tau) != (6,):
                raise ControllerError(f"controller '{self.name}' returned τ of shape {np.shape(tau)} at "
                                       f"t = {t:.3f} s, not (6,): one torque per joint")
            try:
                out.tau[:] = tau
            except (TypeError, ValueError) as err:  # six strings, six objects
                raise ControllerError(f"controller '{self.name}' returned a τ that is not numbers at "
                                      f"t = {t:.3f} s ({err})") from None
        if not np.isfinite(out.tau).all():
            raise ControllerError(f"controller '{self.name}' returned a non-finite τ at t = {t:.3f} s "
                                   f"({np.array2string(out.tau, precision=3)})")
        return out

    #: |t/dt − k| below this is sample k: far above a float clock's drift (≈ 1e-6 after a minute of
    #: 0.1 ms steps), far below a host step (dt/4 puts points at 0.25 and 0.75 of a period)
    CLOCK_TOLERANCE = 1e-3

    def sample(self, t: float) -> int:
        """The reference sample a host simulator's time ``t`` stands for (docs/design.md §9).

        A host's clock is a float sum of its steps (MuJoCo's ``d.time``): after thousands of steps of
        ``dt/4`` it is off the grid by many ulps, either way, and ``floor(t/dt)`` falls one sample short
        whenever it lands just below a grid point. So ``t`` within :attr:`CLOCK_TOLERANCE` periods of a
        grid point ``k·dt`` is sample ``k`` (round); anywhere else it is the last sample before ``t``
        (floor: the zero-order hold a sampled controller applies between its ticks). Clamped to the
        reference's samples.
        """
        x = t / self.dt
        k = round(x)
        if abs(x - k) >= self.CLOCK_TOLERANCE:
            k = int(np.floor(x))
        return min(max(int(k), 0), self.steps - 1)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``τ`` for time ``t`` at reference sample :meth:`sample` ``(t)`` (a copy: safe to keep).

        A sampled controller: the first call that lands on a sample computes τ (and adapts θ̂ once);
        later calls within the same sample — a host stepping at dt/4 — get the held τ, the zero-order
        hold of a real control period, so the adaptation rate does not depend on the host's step.
        """
        k = self.sample(t)
        if self._held is None or self._held[0] != k:
            self._held = (k, self.update(k, t, q, v).tau.copy())
        return self._held[1].copy()

    def errors(self, k: int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Eqs. 2–3 into ``out.e``, ``out.e_dot``, ``out.s`` from the measured state at global step ``k``
        (its row of the block held is left in ``_i``); returns J(q)."""
        i = k - self._k0
        if not 0 <= i < self._n:  # the first step of a block (or a host restarting at t = 0)
            i = self._fetch(k)
        self._i = i
        model, data, out = self.model, self.data, self.out
        if self._kin is not None:
            if self._bound is not out:  # a new block: bind its rows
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
