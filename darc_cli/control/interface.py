"""The controller interface (docs/controllers.md): what a control law receives, returns and declares.

A law is a :class:`ControlLaw` subclass. Each control step the runner
(:class:`darc_cli.control.runner.Controller`) computes the shared kinematics once — the
measured EE pose error ``e`` (Eq. 2), ``ė``, ``s`` (Eq. 3) and ``J(q)`` — into a reused
:class:`Step`, and calls ``law.compute(step, out)``; the law writes ``τ`` (and its force
decomposition) into ``out`` or returns ``τ``. The recorders store every field of ``out``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin
from pydantic import BaseModel

from darc_cli.schema import StrictModel
from darc_cli.taskspace import LWA

if TYPE_CHECKING:
    from darc_cli.reference import ReferenceBlock
    from darc_cli.robot import Robot

__all__ = [
    "CONTROL_LAYOUT",
    "ControlLaw",
    "ControlOutput",
    "ControllerError",
    "LawContext",
    "NoParams",
    "Step",
    "control_views",
    "control_width",
]

#: One step's command and diagnostics, laid out in a single buffer so the loop stores a
#: step with one row copy (the trace keeps the same layout, see ``loop.Trace``).
CONTROL_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("tau", (6,)),  # commanded joint torque
    ("F", (6,)),  # task-space force, τ = Jᵀ F
    ("F_a", (6,)),  # model-based part
    ("F_s1", (6,)),  # feedback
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
    """One step's command and diagnostics (world frame, SI), views into ``buffer``; reused between steps.

    ``tau`` the joint torque; ``F`` the task-space force (``τ = Jᵀ F``) split into ``F_a`` (model-based),
    ``F_s1`` (feedback) and ``F_s2`` (robust); ``e``, ``e_dot``, ``s`` (set by the runner); ``theta_hat``
    the estimate used at this step (set by the runner from the law's ``theta_hat`` before ``compute``).
    """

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


class ControllerError(Exception):
    """A law failed at a step (raised, or returned a τ that is not six finite numbers): the run stops
    there, ``incomplete``, every step before kept."""


class NoParams(StrictModel):
    """A law without parameters of its own."""


@dataclass
class LawContext:
    """What a law is built with: the robot, its own nominal model, the run's period and adapted set.

    ``model``/``data`` are the controller's nominal Pinocchio model (never the plant's) and a ``data``
    the law may use; ``config`` the run's ``[controller]`` table (the built-ins read their gains from it).
    """

    robot: Robot
    model: pin.Model
    data: pin.Data
    frame_id: int
    dt: float
    parameter_set: str
    parameter_names: tuple[str, ...]
    config: Any
    #: the compiled kinematics (``None`` when the extension is not built): solves and J̇q̇ with the step's J
    kinematics: Any = field(default=None, repr=False)


class Step:
    """One control step as the law sees it; the runner reuses one object and refreshes its fields.

    ``k`` the step, ``t`` its time; ``q``, ``v`` the measured joint state; ``J`` the EE Jacobian at ``q``
    (LOCAL_WORLD_ALIGNED); ``e``, ``e_dot``, ``s`` Eqs. 2–3 (views of the output); ``block`` the
    reference block held and ``i`` this step's row in it. The reference sample of the step:
    :attr:`p_d`, :attr:`R_d`, :attr:`xd_dot`, :attr:`xd_ddot`, :attr:`q_d`, :attr:`qd_dot`,
    :attr:`qd_ddot`, :attr:`Y_d`, :attr:`F_nom_d`; :meth:`jdot_qdot` and :meth:`pose` on request.
    """

    __slots__ = ("J", "_ctx", "_jdqd", "_zero", "block", "e", "e_dot", "i", "k", "q", "rows", "s", "t", "v")

    def __init__(self, ctx: LawContext, out: ControlOutput, J: np.ndarray) -> None:
        self._ctx = ctx
        self.k, self.i, self.t = 0, 0, 0.0
        self.q = self.v = np.zeros(ctx.model.nv)
        self.J = J
        self.bind(out)
        self._jdqd, self._zero = np.zeros(6), np.zeros(ctx.model.nv)

    def bind(self, out: ControlOutput) -> None:
        self.e, self.e_dot, self.s = out.e, out.e_dot, out.s

    # the reference sample of this step (rows of the block held)
    @property
    def p_d(self) -> np.ndarray:
        return self.rows.p_d[self.i]  # type: ignore[no-any-return]

    @property
    def R_d(self) -> np.ndarray:
        return self.rows.R_d[self.i]  # type: ignore[no-any-return]

    @property
    def xd_dot(self) -> np.ndarray:
        return self.rows.xd_dot[self.i]  # type: ignore[no-any-return]

    @property
    def xd_ddot(self) -> np.ndarray:
        return self.rows.xd_ddot[self.i]  # type: ignore[no-any-return]

    @property
    def q_d(self) -> np.ndarray:
        return self.rows.q_d[self.i]  # type: ignore[no-any-return]

    @property
    def qd_dot(self) -> np.ndarray:
        return self.rows.qd_dot[self.i]  # type: ignore[no-any-return]

    @property
    def qd_ddot(self) -> np.ndarray:
        return self.rows.qd_ddot[self.i]  # type: ignore[no-any-return]

    @property
    def Y_d(self) -> np.ndarray:
        return self.rows.Y_d[self.i]  # type: ignore[no-any-return]

    @property
    def F_nom_d(self) -> np.ndarray:
        return self.rows.F_nom_d[self.i]  # type: ignore[no-any-return]

    def jdot_qdot(self) -> np.ndarray:
        """``J̇(q, q̇) q̇`` at the measured state: the EE classical acceleration at ``q̈ = 0`` (reused array)."""
        ctx = self._ctx
        if ctx.kinematics is not None:
            ctx.kinematics.jdot_qdot(self.q, self.v, self._jdqd)
            return self._jdqd
        pin.forwardKinematics(ctx.model, ctx.data, self.q, self.v, self._zero)
        return pin.getFrameClassicalAcceleration(ctx.model, ctx.data, ctx.frame_id, LWA).vector  # type: ignore[no-any-return]

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured EE position and rotation ``(p, R)`` (forward kinematics of ``q``; copies)."""
        ctx = self._ctx
        pin.framesForwardKinematics(ctx.model, ctx.data, self.q)
        oMf = ctx.data.oMf[ctx.frame_id]
        return oMf.translation.copy(), oMf.rotation.copy()

    def solve(self, b: np.ndarray, out: np.ndarray, transpose: bool = False) -> np.ndarray:
        """``J⁻¹ b`` (``J⁻ᵀ b`` with ``transpose``) into ``out``, with this step's ``J``."""
        kin = self._ctx.kinematics
        if kin is not None:  # the LU of that same J, compiled
            (kin.solve_transpose if transpose else kin.solve)(b, out)
        else:
            out[:] = np.linalg.solve(self.J.T if transpose else self.J, b)
        return out


class ControlLaw:
    """Base of every controller: override :meth:`compute`; the rest has working defaults.

    Class attributes: ``name`` (what ``--controller`` and ``controller.kind`` call it), ``summary``
    (one line for ``darc controllers``), ``Params`` (a pydantic model of the law's own parameters,
    given in ``[controller.params]``; its fields' descriptions carry the units) and ``gains`` (the
    ``[controller]`` gains a built-in reads: ``K``, ``Lambda``, …).

    Adaptation: a law that estimates ``θ`` sets ``theta_names`` (the adapted set's, from the
    context), ``theta0``, ``theta_min``, ``theta_max`` and keeps its estimate in ``theta_hat``
    (updated in place or replaced in :meth:`compute`); ``adapting`` says whether it moves.
    The runner records the ``theta_hat`` a step used; metrics, ``compare`` and the reports read
    these names and bounds, whatever the law.
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = NoParams
    gains: ClassVar[tuple[str, ...]] = ()
    #: whether the runner checks each τ (finite, six entries): on for plugins, off for the built-ins
    checked: ClassVar[bool] = True

    def __init__(self, ctx: LawContext, params: BaseModel) -> None:
        self.ctx = ctx
        self.params = params
        self.theta_names: tuple[str, ...] = ()
        self.theta0 = self.theta_min = self.theta_max = self.theta_hat = np.zeros(0)
        self.adapting = False

    @classmethod
    def defaults(cls, robot: Robot) -> dict[str, Any]:
        """Per-robot defaults of :attr:`Params` (merged under what ``[controller.params]`` gives)."""
        return {}

    def reset(self) -> None:
        """Back to the initial state (``θ̂ = θ0``, integrators cleared); called before every run."""
        self.theta_hat = self.theta0.copy()

    def use_block(self, block: ReferenceBlock) -> None:
        """A new reference block is held (``block.rows``, steps ``[block.k0, block.k1)``): per-block precomputation."""

    def compute(self, step: Step, out: ControlOutput) -> np.ndarray | None:
        """τ for this step: written into ``out.tau`` (and ``out.F``, ``out.F_a``, …) or returned."""
        raise NotImplementedError(f"{type(self).__name__} does not define compute(step, out)")
