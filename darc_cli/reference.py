"""Desired joint trajectory and desired regressor, precomputed (docs/design.md §3).

From the sampled task-space reference ``(x_d, ẋ_d, ẍ_d)``::

    q_d = IK(x_d)                                (continuous branch, seeded by the last sample)
    q̇_d = J(q_d)⁻¹ ẋ_d
    q̈_d = J(q_d)⁻¹ (ẍ_d − J̇(q_d, q̇_d) q̇_d)
    Y_d = J(q_d)⁻ᵀ Y_θ(q_d, q̇_d, q̈_d)           desired regressor
    F_nom,d = J(q_d)⁻ᵀ τ_nom(q_d, q̇_d, q̈_d)     nominal model term

(``Y_d`` and ``F_nom,d`` are taken at the middle of each hold interval: see
:func:`model_terms`.)

They depend on the reference alone, never on the measured state: what makes
DARC "direct". Computed once per (robot, trajectory, rate, duration, parameter
set), block by block (:class:`ReferenceStream`, :data:`BLOCK` samples aligned to step 0:
a run of any length holds a few blocks), and cached under ``logs/.cache/<key>/`` one file per block
(``DARC_CACHE_DIR`` moves it or, set to ``off``, turns it off; least recently used files beyond
2 GiB are dropped, a reference larger than that is not cached); a reference up to
:data:`WHOLE_MAX_BYTES` is also held whole in memory for the process (:func:`desired_trajectory`).

The feasibility check (reach, branch, limits, velocity, singularity) runs on
the same pass, block by block (only the IK continuation is sequential), so a
reference a simulation would refuse is named with its first bad time, pose and
reason. Before it, the spec must be resolved at the
rate (every move, blend, ramp, waypoint step and period spans enough samples,
and the samples agree with their derivatives: see
:func:`darc_cli.trajectories.check_resolution`), and the samples must fit in
memory (refused before anything is allocated).

The Pinocchio loops (the IK continuation's Newton steps, J and FK, ``J̇ q̇``, the model terms and
their solve) are :mod:`darc_cli.reference_loops`: compiled, one call per block, where the extension
is available, else their readable Python reference (``DARC_NATIVE=0``,
:func:`darc_cli.native.python_only`). The two agree to a few ulps, not bit for bit, so the cache key
names which one computed a reference.
"""

from __future__ import annotations

import math
import os
import uuid
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli.errors import DarcError
from darc_cli.limits import machine_memory
from darc_cli.reference_cache import CACHE_MAX_BYTES, PRUNE_EVERY_BYTES, cache_dir, cache_key, prune
from darc_cli.reference_loops import (
    IK_TOL,
    NEWTON_TRUST,
    compiled_kernels,
    ik_block,
    jdot_qdot,
    kinematics,
    model_terms,
)
from darc_cli.robot import Robot
from darc_cli.taskspace import (
    PARAMETER_SETS,
    TaskSpaceModel,
    parameter_names,
)
from darc_cli.trajectories import (
    Samples,
    Trajectory,
    TrajectorySpec,
    build_trajectory,
    check_resolution,
    load_trajectory_spec,
    robot_override,
    robot_variant,
    unresolved_motion,
)

__all__ = [
    "BYTES_PER_SAMPLE",
    "BYTES_PER_THETA",
    "HELD",
    "IK_TOL",
    "NEWTON_TRUST",
    "WHOLE_MAX_BYTES",
    "DesiredTrajectory",
    "HeldReference",
    "Infeasible",
    "ReferenceBlock",
    "ReferenceInfeasible",
    "ReferenceStream",
    "cache_dir",
    "compiled_kernels",
    "desired_trajectory",
    "ik_block",
    "jdot_qdot",
    "kinematics",
    "model_terms",
    "reference_for",
    "reference_samples",
    "reference_stream",
    "share_reference",
]

#: A joint moving more than this in one sample means IK jumped to another branch.
BRANCH_JUMP = 0.2  # rad


@dataclass(frozen=True)
class DesiredTrajectory:
    """Everything the controllers need from the reference, one row per control step."""

    t: np.ndarray  # (N,)
    p_d: np.ndarray  # (N, 3)
    R_d: np.ndarray  # (N, 3, 3)
    xd_dot: np.ndarray  # (N, 6) (ṗ_d, ω_d)
    xd_ddot: np.ndarray  # (N, 6) (p̈_d, ω̇_d)
    q_d: np.ndarray  # (N, 6)
    qd_dot: np.ndarray  # (N, 6)
    qd_ddot: np.ndarray  # (N, 6)
    Y_d: np.ndarray  # (N, 6, p)
    F_nom_d: np.ndarray  # (N, 6)
    sigma_min: np.ndarray  # (N,) σ_min(J(q_d))
    parameter_set: str
    parameter_names: tuple[str, ...]

    @property
    def steps(self) -> int:
        return self.t.size


@dataclass(frozen=True)
class Infeasible:
    """Why a reference cannot be tracked: the first bad sample."""

    time: float
    position: np.ndarray
    rpy: np.ndarray
    reason: str

    def message(self, trajectory: str, robot: str) -> str:
        p = ", ".join(f"{x:.3f}" for x in self.position)
        rpy = ", ".join(f"{x:.3f}" for x in self.rpy)
        return (
            f"trajectory '{trajectory}' is infeasible on {robot} at t = {self.time:.3f} s "
            f"(EE at [{p}] m, rpy [{rpy}] rad): {self.reason}"
        )


HELD: dict[str, DesiredTrajectory] = {}


def reference_for(
    robot: Robot, trajectory: str, scale: float | None = None, spec: TrajectorySpec | None = None
) -> tuple[Trajectory, float]:
    """Build the named trajectory (or its already loaded ``spec``) at the robot's home EE pose,
    with the spec's per-robot scale."""
    spec = load_trajectory_spec(trajectory) if spec is None else spec
    override = robot_override(spec, robot.name)
    if override.skip:
        variant = _variant(trajectory, robot.name)
        raise DarcError(
            f"trajectory '{spec.name}' is not meant for {robot.name}: {override.skip}",
            f"or run {robot.name}'s own variant, -t {variant}" if variant is not None
            else "pick another trajectory (see `darc trajectories`)",
        )
    s = override.scale if scale is None else scale
    p0, R0 = TaskSpaceModel(robot).pose(robot.q_home)
    return build_trajectory(spec, p0, R0, scale=s), s


def _variant(trajectory: str, robot: str) -> str | None:
    """The robot's own variant of a path not meant for it, if one exists (never an error of its own)."""
    try:
        return robot_variant(trajectory, robot)
    except DarcError:
        return None


def desired_trajectory(
    robot: Robot,
    trajectory: str,
    rate: float,
    duration: float,
    parameter_set: str,
    *,
    use_cache: bool = True,
    scale: float | None = None,
) -> DesiredTrajectory:
    """``q_d, q̇_d, q̈_d, Y_d, F_nom,d`` at ``rate`` over ``duration``, held whole (raises
    :class:`ReferenceInfeasible`, a :class:`DarcError`, if infeasible anywhere).

    The blocks of :func:`reference_stream` concatenated (the same bits); refused before anything
    is allocated if the whole would not fit in half the memory. References up to
    :data:`WHOLE_MAX_BYTES` are kept in memory for the process (campaign workers share them).
    """
    stream = reference_stream(robot, trajectory, rate, duration, parameter_set, use_cache=use_cache, scale=scale)
    return stream.whole()


def reference_stream(
    robot: Robot,
    trajectory: str,
    rate: float,
    duration: float,
    parameter_set: str,
    *,
    use_cache: bool = True,
    scale: float | None = None,
) -> ReferenceStream | HeldReference:
    """The reference of :func:`desired_trajectory` as a stream of :data:`BLOCK`-row blocks computed on
    demand (nothing is computed here: :meth:`ReferenceStream.block_at` does it, the first call
    checks the path's resolution). A reference already held whole in memory comes back as a
    :class:`HeldReference`."""
    spec = load_trajectory_spec(trajectory)
    traj, s = reference_for(robot, trajectory, scale, spec)
    check_resolution(spec, rate)
    if parameter_set not in PARAMETER_SETS:
        raise DarcError(f"unknown parameter set '{parameter_set}'", f"choose one of: {', '.join(PARAMETER_SETS)}")
    names = tuple(parameter_names(parameter_set, list(robot.model.names[1:])))
    steps = reference_samples(duration, rate, len(names), check_memory=False)
    key = cache_key(robot, trajectory, spec, s, rate, steps, parameter_set)
    if use_cache and key in HELD:
        return HeldReference(HELD[key])
    folder = cache_dir() if use_cache else None
    stream = ReferenceStream(robot, traj, spec.name, rate, steps, parameter_set, names,
                             key=key, folder=None if folder is None else folder / key, remember=use_cache)
    if stream.nbytes > CACHE_MAX_BYTES:  # a reference larger than the whole cache is simply not cached
        stream.folder = None
    return stream


def share_reference(robot: Robot, trajectory: str, rate: float, duration: float, parameter_set: str) -> None:
    """Compute a reference once so other processes find it (a campaign, before its fan-out): a small one
    whole (memory and disk), a larger one block by block into the disk cache (bounded memory); one
    larger than the cache, or with the cache off, is left to each run to stream."""
    stream = reference_stream(robot, trajectory, rate, duration, parameter_set)
    if isinstance(stream, HeldReference) or (stream.folder is not None and stream.all_cached()):
        return  # already where the other processes look: reading it here would be work for nothing
    if stream.nbytes <= WHOLE_MAX_BYTES:
        stream.whole()
    elif stream.folder is not None:
        for b in range(stream.blocks):
            stream.block_at(b * BLOCK)


#: bytes held per reference sample: the samples, q_d and its rates, F_nom,d, and Y_d (per θ) with temporaries
BYTES_PER_SAMPLE, BYTES_PER_THETA = 8 * 120, 8 * 12


def reference_samples(duration: float, rate: float, n_theta: int, *, check_memory: bool = True) -> int:
    """Samples of a reference of ``duration`` at ``rate``; refused before allocating if they would not fit
    held whole (``check_memory``; a stream holds a few blocks whatever the duration).

    Half of this machine's memory is the limit (``simulate`` checks its larger trace
    buffers the same way before it gets here).
    """
    if not (isinstance(rate, int | float) and math.isfinite(rate) and rate > 0):
        raise DarcError(f"control rate {rate!r} Hz must be a finite number > 0", "e.g. 1000 Hz")
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= 0):
        raise DarcError(f"duration {duration!r} s must be a finite number >= 0", "give the run's length in seconds")
    samples = duration * rate
    need = samples * (BYTES_PER_SAMPLE + BYTES_PER_THETA * n_theta)
    have = _memory() if check_memory else None
    if not math.isfinite(samples) or (have is not None and need > 0.5 * have):
        have_text = f"this machine's {have / 2**30:.0f} GiB" if have is not None else "any machine's memory"
        raise DarcError(
            f"a {duration:g} s reference at {rate:g} Hz has {samples:.3g} samples and needs ≈ {need / 2**30:.3g} GiB, "
            f"more than half of {have_text}",
            "shorten the duration or lower the control rate",
        )
    return max(1, round(samples))


def _memory() -> int | None:
    """Physical memory in bytes, None where the system does not say."""
    return machine_memory()


def _frozen(desired: DesiredTrajectory) -> DesiredTrajectory:
    """Cached references are shared by every run: make their arrays read-only."""
    for f in fields(desired):
        value = getattr(desired, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return desired


def compute_desired(
    robot: Robot, samples: Samples, parameter_set: str, *, margin: float | None = None
) -> tuple[DesiredTrajectory, Infeasible | None]:
    """IK, joint rates, regressor; the first infeasibility found, if any.

    Only the IK continuation is sequential (:func:`ik_block`); everything that is
    independent across samples once ``q_d`` is known (the round-trip check, Jacobians,
    ``σ_min``, the joint rates, ``J̇ q̇``, the feasibility checks, ``Y_d``, ``F_nom,d``)
    is batched, block by block, so an infeasible path stops within one block of its
    first bad sample. On an infeasible sample the arrays from it on are left zero
    (``σ_min`` is kept at a singular or too fast sample, where it was computed).
    """
    if parameter_set not in PARAMETER_SETS:
        raise DarcError(f"unknown parameter set '{parameter_set}'", f"choose one of: {', '.join(PARAMETER_SETS)}")
    ts = TaskSpaceModel(robot)
    kin = compiled_kernels(robot)
    margin = robot.spec.limit_margin if margin is None else margin
    names = tuple(parameter_names(parameter_set, list(robot.model.names[1:])))
    N = samples.t.size
    xd_dot = np.hstack((samples.v, samples.w))
    xd_ddot = np.hstack((samples.a, samples.dw))
    q_d = np.zeros((N, 6))
    qd_dot = np.zeros((N, 6))
    qd_ddot = np.zeros((N, 6))
    Y_d = np.zeros((N, 6, len(names)))
    F_nom = np.zeros((N, 6))
    sig = np.zeros(N)
    bad: Infeasible | None = None
    dt = float(samples.t[1] - samples.t[0]) if N > 1 else 0.0
    for start in range(0, N, BLOCK):
        stop = min(N, start + BLOCK)
        bad = _reference_block(robot, ts, samples, xd_dot, xd_ddot, margin, start, stop, q_d, qd_dot, qd_ddot, sig,
                               kin)
        if bad is not None:
            break
    if bad is None:
        model_terms(robot, q_d, qd_dot, qd_ddot, dt, parameter_set, Y_d, F_nom, kin=kin)
    desired = DesiredTrajectory(
        t=samples.t.copy(),
        p_d=samples.p.copy(),
        R_d=samples.R.copy(),
        xd_dot=xd_dot,
        xd_ddot=xd_ddot,
        q_d=q_d,
        qd_dot=qd_dot,
        qd_ddot=qd_ddot,
        Y_d=Y_d,
        F_nom_d=F_nom,
        sigma_min=sig,
        parameter_set=parameter_set,
        parameter_names=names,
    )
    return desired, bad


#: samples per block of the batched pass: bounds the temporaries and the work past a first bad sample
BLOCK = 2048
def _rotation_residual(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``|log₃(R_d Rᵀ)|`` for stacks, exact to O(θ³) where θ is small, ∞ where it is not (not small: not converged)."""
    E = R_d @ np.swapaxes(R, 1, 2)
    w = 0.5 * np.stack((E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]), axis=1)
    theta = np.linalg.norm(w, axis=1)  # sin θ
    return np.where(np.trace(E, axis1=1, axis2=2) > 3.0 - 1e-6, theta, np.inf)


def _reference_block(
    robot: Robot, ts: TaskSpaceModel, samples: Samples, xd_dot: np.ndarray, xd_ddot: np.ndarray, margin: float,
    start: int, stop: int, q_d: np.ndarray, qd_dot: np.ndarray, qd_ddot: np.ndarray, sig: np.ndarray,
    kin: Any | None = None,
) -> Infeasible | None:
    """``q_d, q̇_d, q̈_d, σ_min`` on samples ``[start, stop)`` with every feasibility check; the first bad sample
    (the Pinocchio loops compiled with ``kin``, :func:`compiled_kernels`)."""
    done, failed = ik_block(ts, samples, robot.q_home, start, stop, q_d, kin=kin)
    s = slice(start, done)
    J, p, R = kinematics(ts, q_d[s], kin=kin)
    # the round trip: a Newton step that did not land within IK_TOL is finished by the full IK
    pos_err = np.linalg.norm(samples.p[s] - p, axis=1)
    rot_err = _rotation_residual(samples.R[s], R)
    for i in np.flatnonzero(~((pos_err < IK_TOL) & (rot_err < IK_TOL))):
        k = start + int(i)
        result = ts.ik(samples.p[k], samples.R[k], q_d[k], tol=IK_TOL, max_iter=100)
        if not result.success:
            done, failed, s = k, result, slice(start, k)
            J, p, R = J[:i], p[:i], R[:i]
            break
        q_d[k] = result.q
        J[i] = ts.jacobian(result.q)
    q = q_d[s]
    n = q.shape[0]
    sig[s] = np.linalg.svd(J, compute_uv=False)[:, -1] if n else 0.0
    with np.errstate(all="ignore"):  # a singular J gives inf rates: refused below as a singularity
        v = np.linalg.solve(J, xd_dot[s][..., None])[..., 0] if n else np.zeros((0, 6))
    # each check's first bad sample, in the order of the sequential pass: branch, limits, σ_min, speed
    lo, hi, vmax = robot.q_min + margin, robot.q_max - margin, robot.v_max
    prev = q_d[start - 1] if start > 0 else q[0] if n else robot.q_home
    step = np.abs(np.diff(q, axis=0, prepend=prev[None]))
    checks = (
        np.any(step > BRANCH_JUMP, axis=1),
        np.any((q < lo) | (q > hi), axis=1),
        sig[s] < robot.spec.singular_threshold,
        np.any(np.abs(v) > vmax, axis=1),
    )
    first = [int(np.argmax(c)) if c.any() else n for c in checks]
    i = min(first)  # rows [0, i) are good; the failed IK, if any, is at row n
    qd_dot[start : start + i] = v[:i]
    if i:
        jdq = jdot_qdot(ts, q[:i], v[:i], kin=kin)
        qd_ddot[start : start + i] = np.linalg.solve(J[:i], (xd_ddot[start : start + i] - jdq)[..., None])[..., 0]
    k = start + i
    if i == n and failed is None:
        return None
    if i == n and failed is not None:
        q_d[k:stop] = sig[k:stop] = 0.0
        residual = f"{failed.position_error * 1e3:.2f} mm, {failed.rotation_error * 1e3:.2f} mrad"
        return _fail(samples, k, f"out of reach (IK residual {residual})")
    reason = first.index(i)
    if reason == 0:
        jumps = q[i] - (q[i - 1] if i else prev)
        j = int(np.argmax(np.abs(jumps)))
        why = f"IK changed branch (joint {j + 1} jumps {jumps[j]:+.3f} rad in one sample)"
    elif reason == 1:
        j = int(np.flatnonzero((q[i] < lo) | (q[i] > hi))[0])
        why = (f"joint {j + 1} at {q[i, j]:.3f} rad passes its limit [{robot.q_min[j]:.3f}, {robot.q_max[j]:.3f}]"
               f" with margin {margin} rad")
    elif reason == 2:
        why = f"too close to a singularity (σ_min(J) = {sig[k]:.2e} < {robot.spec.singular_threshold})"
    else:
        j = int(np.flatnonzero(np.abs(v[i]) > vmax)[0])
        over_by = 100.0 * (abs(v[i, j]) / vmax[j] - 1.0)
        why = f"joint {j + 1} needs {abs(v[i, j]):.4g} rad/s, {over_by:.2g} % above its limit {vmax[j]:.4g} rad/s"
    q_d[k:stop] = 0.0  # only now: q is a view of these rows
    sig[k + (1 if reason >= 2 else 0) : stop] = 0.0  # σ_min was computed at a singular or too fast sample
    return _fail(samples, k, why)


def _fail(samples: Samples, k: int, reason: str) -> Infeasible:
    return Infeasible(float(samples.t[k]), samples.p[k].copy(), pin.rpy.matrixToRpy(samples.R[k]), reason)


# --------------------------------------------------------------------------
# The reference as a stream of blocks (a run of any length in bounded memory)
# --------------------------------------------------------------------------

#: a reference up to this size is held whole (computed up front by ``prepare``, kept in memory for
#: the process, shared by a campaign's runs); a larger one streams block by block. 64 MiB is ≈ 44 s
#: at 1 kHz with the 22 parameters of ``payload+friction`` (≈ 1.5 KB per sample).
WHOLE_MAX_BYTES = 64 * 2**20
#: finished blocks a stream keeps in memory (the loop's, the controller's look-ahead, a recorder's)
KEEP_BLOCKS = 4


class ReferenceInfeasible(DarcError):  # noqa: N818 (the name the loop and the brief use)
    """The reference cannot be tracked from some sample on: today's one-line message (its first bad
    time, pose and reason) and fix. Raised by :func:`desired_trajectory` and ``prepare`` when the path is
    refused up front, and by a stream's :meth:`ReferenceStream.block_at` when a streamed run reaches a
    block it cannot compute (the loop stops there, ``stop_reason = "reference infeasible: …"``): the
    block before the first bad sample is the last one delivered (the midpoint model terms of a block's
    last row need the next block's first row)."""

    FIX = "shrink or slow the path (its spec, or robots.<name>.scale), or choose another robot or home pose"

    def __init__(self, message: str, time: float) -> None:
        super().__init__(message, self.FIX)
        self.message = message
        self.time = time  # s, the first bad sample


@dataclass(frozen=True)
class ReferenceBlock:
    """Rows ``[k0, k0 + rows.steps)`` of a reference and the task-space acceleration ``ẍ_d`` of the row
    after them (the row itself at the run's end): computed torque's hold-midpoint look-ahead."""

    k0: int
    rows: DesiredTrajectory
    xd_ddot_next: np.ndarray  # (6,)

    @property
    def k1(self) -> int:
        return self.k0 + self.rows.steps


def _row_slice(desired: DesiredTrajectory, k0: int, k1: int) -> DesiredTrajectory:
    arrays = {f.name: getattr(desired, f.name)[k0:k1] for f in fields(desired)
              if isinstance(getattr(desired, f.name), np.ndarray)}
    return DesiredTrajectory(**(arrays | {"parameter_set": desired.parameter_set,
                                         "parameter_names": desired.parameter_names}))


def _concat(parts: list[DesiredTrajectory]) -> DesiredTrajectory:
    if len(parts) == 1:
        return parts[0]
    arrays = {f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(DesiredTrajectory)
              if isinstance(getattr(parts[0], f.name), np.ndarray)}
    return DesiredTrajectory(**(arrays | {"parameter_set": parts[0].parameter_set,
                                         "parameter_names": parts[0].parameter_names}))


class HeldReference:
    """A reference held whole, behind the interface of :class:`ReferenceStream` (one block: all rows)."""

    def __init__(self, desired: DesiredTrajectory) -> None:
        self.desired = desired
        self.steps = desired.steps
        self.parameter_set = desired.parameter_set
        self.parameter_names = desired.parameter_names
        self.dt = float(desired.t[1] - desired.t[0]) if desired.steps > 1 else 1e-3
        self._block = ReferenceBlock(0, desired, desired.xd_ddot[-1])
        self.nbytes = sum(getattr(desired, f.name).nbytes for f in fields(desired)
                          if isinstance(getattr(desired, f.name), np.ndarray))

    def block_at(self, k: int) -> ReferenceBlock:
        return self._block

    def held(self) -> DesiredTrajectory | None:
        return self.desired

    def rows(self, k0: int, k1: int) -> DesiredTrajectory:
        return _row_slice(self.desired, max(0, k0), min(k1, self.steps))

    def whole(self) -> DesiredTrajectory:
        return self.desired

    def path(self, every: int = 1) -> np.ndarray:
        return self.desired.p_d[:: max(1, int(every))]


@dataclass
class _Stage1:
    """A block's sequential pass: the task-space samples, ``q_d``, the rates, ``σ_min`` (rows of the block)."""

    samples: Samples
    xd_dot: np.ndarray
    xd_ddot: np.ndarray
    q_d: np.ndarray
    qd_dot: np.ndarray
    qd_ddot: np.ndarray
    sig: np.ndarray
    bad: Infeasible | None
    good: int  # rows before the first bad sample


class ReferenceStream:
    """The reference of :func:`desired_trajectory`, computed :data:`BLOCK` rows at a time on demand.

    Blocks are aligned to :data:`BLOCK` from step 0, the blocks :func:`compute_desired` works in, so
    each is bit-identical to those rows of the whole: the IK continuation is carried from the previous
    block (its last three ``q_d``: the predictor and the branch check), and the hold-midpoint model
    terms of a block's last row take the next block's first rates (one sample of look-ahead, docs/design.md
    §3). At most :data:`KEEP_BLOCKS` finished blocks (and as many sequential passes) are held; in
    order, each block is computed once. On disk (``folder``) each block is one ``.npz`` in the
    reference's key folder, so a second run loads instead of computing (``computed`` and ``loaded``
    count both). The path's resolution is checked before the first block is computed
    (:func:`~darc_cli.trajectories.unresolved_motion` on the samples up to the trajectory's end: past
    it the pose is held, with nothing to resolve).
    """

    def __init__(self, robot: Robot, traj: Trajectory, name: str, rate: float, steps: int, parameter_set: str,
                 names: tuple[str, ...], *, key: str = "", folder: Path | None = None, remember: bool = True) -> None:
        self.robot, self.traj, self.name, self.rate, self.steps = robot, traj, name, float(rate), steps
        self.parameter_set, self.parameter_names = parameter_set, names
        self.key, self.folder, self.remember = key, folder, remember
        self.blocks = -(-steps // BLOCK)
        # dt as compute_desired takes it from the sample times t = arange(N) / rate
        self._dt = float(np.float64(1.0) / self.rate - 0.0) if steps > 1 else 0.0
        self.dt = self._dt if steps > 1 else 1e-3
        self.nbytes = steps * (8 * (1 + 3 + 9 + 6 * 6 + 1) + 48 * len(names))
        self._ts = TaskSpaceModel(robot)
        # chosen once, with the key (reference_stream): a stream's blocks all come from one implementation
        self._kin = compiled_kernels(robot)
        self._stage1: dict[int, _Stage1] = {}
        self._done: dict[int, ReferenceBlock] = {}
        self._whole: DesiredTrajectory | None = None
        self._checked = False
        self.computed = self.loaded = 0
        self._unpruned = PRUNE_EVERY_BYTES  # bytes saved since the last prune of the cache: the first block prunes

    # -- the interface the controllers, Prepared.inputs and the views use --

    @property
    def held_blocks(self) -> int:
        """Blocks kept in memory now (at most :data:`KEEP_BLOCKS`)."""
        return len(self._done)
    def block_at(self, k: int) -> ReferenceBlock:
        """The block holding step ``k`` (clamped to the run); raises :class:`ReferenceInfeasible`."""
        return self._block(min(max(int(k), 0), self.steps - 1) // BLOCK)

    def rows(self, k0: int, k1: int) -> DesiredTrajectory:
        """Rows ``[k0, k1)`` (clipped to the run): views of one block, or a copy spanning several."""
        k0, k1 = max(0, k0), min(k1, self.steps)
        if k1 <= k0:
            return _row_slice(self._block(0).rows, 0, 0)
        parts = []
        for b in range(k0 // BLOCK, (k1 - 1) // BLOCK + 1):
            start = b * BLOCK
            parts.append(_row_slice(self._block(b).rows, max(k0, start) - start, min(k1, start + BLOCK) - start))
        return _concat(parts)

    def held(self) -> DesiredTrajectory | None:
        """The whole reference if it is already in memory (nothing computed or loaded), else None."""
        if self._whole is None and self.remember:
            return HELD.get(self.key)
        return self._whole

    def all_cached(self) -> bool:
        """Whether every block is in memory or in the disk cache: reading them all computes nothing."""
        return all(b in self._done or ((path := self._file(b)) is not None and path.exists())
                   for b in range(self.blocks))

    def whole(self) -> DesiredTrajectory:
        """Every row held at once (kept, and remembered for the process when small): what
        ``prep.desired`` materializes on first access. Refused if it would not fit in memory."""
        if self._whole is not None:
            return self._whole
        if self.remember and self.key in HELD:
            self._whole = HELD[self.key]
            return self._whole
        reference_samples(self.steps / self.rate, self.rate, len(self.parameter_names))
        whole = _frozen(_concat([self._block(b).rows for b in range(self.blocks)]))
        if self.remember and self.nbytes <= WHOLE_MAX_BYTES:
            HELD[self.key] = whole
        self._whole = whole
        return whole

    def path(self, every: int = 1) -> np.ndarray:
        """``p_d[::every]`` from the task-space samples alone (no IK), sampled a block's worth at a time."""
        every = max(1, int(every))
        k = np.arange(0, self.steps, every)
        out = np.empty((k.size, 3))
        chunk = max(1, 16 * BLOCK // every) if every < 16 * BLOCK else 1
        for i in range(0, k.size, chunk):
            out[i : i + chunk] = self.traj.sample(k[i : i + chunk] / self.rate).p
        return out

    # -- blocks --
    def _block(self, b: int) -> ReferenceBlock:
        done = self._done.get(b)
        if done is not None:
            return done
        block = self._load(b)
        if block is None:
            block = self.compute_block(b)
            self.save(b, block)
        self._done[b] = block
        while len(self._done) > KEEP_BLOCKS:
            self._done.pop(next(iter(self._done)))
        return block

    def _bounds(self, b: int) -> tuple[int, int]:
        return b * BLOCK, min(self.steps, (b + 1) * BLOCK)

    def compute_block(self, b: int) -> ReferenceBlock:
        s1 = self._pass(b)
        if s1.bad is not None:
            raise ReferenceInfeasible(s1.bad.message(self.name, self.robot.name), s1.bad.time)
        start, stop = self._bounds(b)
        n = stop - start
        rows = (s1.q_d, s1.qd_dot, s1.qd_ddot)
        if b + 1 < self.blocks:  # the look-ahead row the midpoint model terms of the last row need
            nxt = self._pass(b + 1)
            if nxt.good == 0 and nxt.bad is not None:
                raise ReferenceInfeasible(nxt.bad.message(self.name, self.robot.name), nxt.bad.time)
            rows = tuple(np.vstack((x, y[:1])) for x, y in zip(rows, (nxt.q_d, nxt.qd_dot, nxt.qd_ddot), strict=True))
            xd_ddot_next = nxt.xd_ddot[0].copy()
        else:
            xd_ddot_next = s1.xd_ddot[-1].copy()
        m = rows[0].shape[0]
        Y_d, F_nom = np.zeros((m, 6, len(self.parameter_names))), np.zeros((m, 6))
        model_terms(self.robot, *rows, self._dt, self.parameter_set, Y_d, F_nom, kin=self._kin)
        smp = s1.samples
        desired = _frozen(DesiredTrajectory(
            t=smp.t, p_d=smp.p, R_d=smp.R, xd_dot=s1.xd_dot, xd_ddot=s1.xd_ddot, q_d=s1.q_d, qd_dot=s1.qd_dot,
            qd_ddot=s1.qd_ddot, Y_d=Y_d[:n], F_nom_d=F_nom[:n], sigma_min=s1.sig,
            parameter_set=self.parameter_set, parameter_names=self.parameter_names))
        self.computed += 1
        return ReferenceBlock(start, desired, xd_ddot_next)

    def _pass(self, b: int) -> _Stage1:
        """Block ``b``'s sequential pass, the earlier blocks' first where their last ``q_d`` are not at hand."""
        if b in self._stage1:
            return self._stage1[b]
        first = b
        while first > 0 and self._tail(first - 1) is None:
            first -= 1
        for c in range(first, b + 1):
            if c in self._stage1:
                continue
            tail = None if c == 0 else self._tail(c - 1)
            if c > 0 and tail is None:  # the block before failed (just computed): nothing to carry on from
                bad = self._stage1[c - 1].bad
                assert bad is not None
                raise ReferenceInfeasible(bad.message(self.name, self.robot.name), bad.time)
            self._stage1[c] = self._run_pass(c, tail)
            while len(self._stage1) > KEEP_BLOCKS:
                self._stage1.pop(next(iter(self._stage1)))
        return self._stage1[b]

    def _tail(self, b: int) -> np.ndarray | None:
        """The last (up to) three ``q_d`` of block ``b`` if known without computing it (None if it failed)."""
        if b in self._stage1:
            s1 = self._stage1[b]
            return s1.q_d[-3:] if s1.bad is None else None
        if b in self._done:
            return self._done[b].rows.q_d[-3:]
        block = self._load(b)
        return None if block is None else block.rows.q_d[-3:]

    def _run_pass(self, b: int, tail: np.ndarray | None) -> _Stage1:
        if not self._checked:
            self._check_resolution()
        start, stop = self._bounds(b)
        off = 0 if tail is None else tail.shape[0]
        samples = self.traj.sample(np.arange(start - off, stop) / self.rate)
        m = off + stop - start
        xd_dot = np.hstack((samples.v, samples.w))
        xd_ddot = np.hstack((samples.a, samples.dw))
        q_d, qd_dot, qd_ddot, sig = np.zeros((m, 6)), np.zeros((m, 6)), np.zeros((m, 6)), np.zeros(m)
        if tail is not None:
            q_d[:off] = tail
        margin = self.robot.spec.limit_margin
        bad = _reference_block(self.robot, self._ts, samples, xd_dot, xd_ddot, margin, off, m, q_d, qd_dot, qd_ddot,
                               sig, self._kin)
        good = stop - start if bad is None else round(bad.time * self.rate) - start
        rows = slice(off, m)
        kept = Samples(t=samples.t[rows], p=samples.p[rows], R=samples.R[rows], v=samples.v[rows],
                       w=samples.w[rows], a=samples.a[rows], dw=samples.dw[rows])
        return _Stage1(kept, xd_dot[rows], xd_ddot[rows], q_d[rows], qd_dot[rows], qd_ddot[rows], sig[rows], bad,
                       good)

    def _check_resolution(self) -> None:
        # past the trajectory's end every sample holds its final pose at rest: no change to resolve
        n = min(self.steps, math.floor(self.traj.duration * self.rate) + 2)
        samples = self.traj.sample(np.arange(n) / self.rate)
        unresolved = unresolved_motion(self.traj, samples)
        if unresolved is not None:
            raise DarcError(
                f"trajectory '{self.name}' is not resolved at {self.rate:g} Hz: {unresolved}",
                "raise the control rate or slow that part of the path",
            )
        self._checked = True

    # -- the disk cache, one file per block --
    def _file(self, b: int) -> Path | None:
        return None if self.folder is None else self.folder / f"b{b:06d}.npz"

    def _load(self, b: int) -> ReferenceBlock | None:
        path = self._file(b)
        if path is None or not path.exists():
            return None
        start, stop = self._bounds(b)
        try:
            with np.load(path) as z:
                values = {f.name: z[f.name] for f in fields(DesiredTrajectory)}
                nxt = z["xd_ddot_next"]
            values["parameter_set"] = str(values["parameter_set"])
            values["parameter_names"] = tuple(str(x) for x in values["parameter_names"])
            desired = DesiredTrajectory(**values)
            rows = {v.shape[0] if v.ndim else -1 for v in values.values() if isinstance(v, np.ndarray)}
            if (rows != {stop - start} or desired.Y_d.shape[1:] != (6, len(self.parameter_names))
                    or desired.parameter_names != self.parameter_names or nxt.shape != (6,)):
                raise ValueError(f"{path.name}: inconsistent array shapes")
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            try:
                path.unlink(missing_ok=True)  # a damaged cache entry is recomputed, never trusted
            except OSError:  # a read-only cache: recompute, leave it
                pass
            return None
        try:
            os.utime(path)  # recently used: kept longest by _prune
        except OSError:
            pass
        self.loaded += 1
        return ReferenceBlock(start, _frozen(desired), nxt)

    def save(self, b: int, block: ReferenceBlock) -> None:
        """Write block ``b`` to the disk cache (if any): whole or not at all, and a read-only or full disk
        costs a later run a recomputation, nothing else. Prunes the cache every :data:`PRUNE_EVERY_BYTES`."""
        path = self._file(b)
        if path is None:
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # a private temporary name: parallel runs of a sweep may write the same block at once
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp.npz")
            desired = block.rows
            arrays = {f.name: getattr(desired, f.name) for f in fields(desired)}
            arrays["parameter_names"] = np.array(desired.parameter_names)
            np.savez(tmp, xd_ddot_next=block.xd_ddot_next, **arrays)
            size = tmp.stat().st_size
            tmp.replace(path)  # atomic: a concurrent reader never sees half a file
            # pruning walks the whole cache: once per PRUNE_EVERY_BYTES written, not per block
            if self._unpruned + size >= PRUNE_EVERY_BYTES:
                prune(path.parent.parent, keep=path.parent)
                self._unpruned = 0
            else:
                self._unpruned += size
        except OSError:  # a read-only or full disk costs the next run a recomputation, nothing else
            pass
