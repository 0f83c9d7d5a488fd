"""Desired joint trajectory and desired regressor, precomputed (DESIGN.md §3).

From the sampled task-space reference ``(x_d, ẋ_d, ẍ_d)``::

    q_d = IK(x_d)                                (continuous branch, seeded by the last sample)
    q̇_d = J(q_d)⁻¹ ẋ_d
    q̈_d = J(q_d)⁻¹ (ẍ_d − J̇(q_d, q̇_d) q̇_d)
    Y_d = J(q_d)⁻ᵀ Y_θ(q_d, q̇_d, q̈_d)           desired regressor
    F_nom,d = J(q_d)⁻ᵀ τ_nom(q_d, q̇_d, q̈_d)     nominal model term

(``Y_d`` and ``F_nom,d`` are taken at the middle of each hold interval: see
:func:`_model_terms`.)

They depend on the reference alone, never on the measured state: what makes
DARC "direct". Computed once per (robot, trajectory, rate, duration, parameter
set) and cached in memory and under ``logs/.cache/`` (``DARC_CACHE_DIR`` moves it or, set to
``off``, turns it off; least recently used entries beyond 2 GiB are dropped).

The feasibility check (reach, branch, limits, velocity, singularity) runs on
the same pass, so a reference a simulation would refuse is named with its
first bad time, pose and reason. Before it, the spec must be resolved at the
rate (every move, blend, ramp, waypoint step and period spans enough samples,
and the samples agree with their derivatives: see
:func:`darc_cli.trajectories.check_resolution`), and the samples must fit in
memory (refused before anything is allocated).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import uuid
import zipfile
from dataclasses import dataclass, fields
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from darc_cli import __version__
from darc_cli.errors import DarcError
from darc_cli.identification import Identifiability, identifiability
from darc_cli.robot import Robot
from darc_cli.taskspace import (
    PARAMETER_SETS,
    TaskSpaceModel,
    parameter_names,
    singularity_measures,
)
from darc_cli.trajectories import (
    Samples,
    Trajectory,
    TrajectorySpec,
    build_trajectory,
    check_resolution,
    load_trajectory_spec,
    robot_override,
    unresolved_motion,
)

__all__ = [
    "DesiredTrajectory",
    "Excitation",
    "Infeasible",
    "cache_dir",
    "desired_trajectory",
    "excitation",
    "reference_for",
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


#: ``DARC_CACHE_DIR=PATH`` moves the disk cache, ``DARC_CACHE_DIR=off`` turns it off
CACHE_ENV = "DARC_CACHE_DIR"
#: the disk cache keeps the most recently used entries up to this size
CACHE_MAX_BYTES = 2 * 2**30


def cache_dir() -> Path | None:
    """Where references are cached on disk (``logs/.cache`` unless ``DARC_CACHE_DIR`` says), None when off."""
    where = os.environ.get(CACHE_ENV)
    if where is not None and where.strip().lower() in ("off", "0", "none", ""):
        return None
    return Path(where).expanduser() if where else Path(__file__).resolve().parents[1] / "logs" / ".cache"


@cache
def _code_hash() -> str:
    """The source of every module a reference depends on: a code change invalidates the cache."""
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in ("reference.py", "trajectories.py", "trajectories_fourier.py", "taskspace.py", "robot.py"):
        digest.update((here / name).read_bytes())
    return digest.hexdigest()


def _prune(folder: Path, keep: Path) -> None:
    """Drop the least recently used entries beyond :data:`CACHE_MAX_BYTES` (never ``keep``)."""
    entries = []
    for path in folder.glob("*.npz"):
        try:
            st = path.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in entries)
    for _, size, path in sorted(entries):
        if total <= CACHE_MAX_BYTES:
            break
        if path != keep:
            path.unlink(missing_ok=True)
            total -= size


_MEMORY: dict[str, DesiredTrajectory] = {}


def reference_for(
    robot: Robot, trajectory: str, scale: float | None = None, spec: TrajectorySpec | None = None
) -> tuple[Trajectory, float]:
    """Build the named trajectory (or its already loaded ``spec``) at the robot's home EE pose,
    with the spec's per-robot scale."""
    spec = load_trajectory_spec(trajectory) if spec is None else spec
    override = robot_override(spec, robot.name)
    if override.skip:
        raise DarcError(
            f"trajectory '{spec.name}' is not meant for {robot.name}: {override.skip}",
            "pick another trajectory (see `darc trajectories`)",
        )
    s = override.scale if scale is None else scale
    p0, R0 = TaskSpaceModel(robot).pose(robot.q_home)
    return build_trajectory(spec, p0, R0, scale=s), s


def _key(robot: Robot, trajectory: str, spec: TrajectorySpec, scale: float, rate: float, steps: int,
         parameter_set: str) -> str:
    payload = {
        "darc": __version__,
        "code": _code_hash(),
        "pinocchio": pin.__version__,
        "urdf": hashlib.sha256(robot.urdf_path.read_bytes()).hexdigest(),
        "robot": robot.spec.model_dump(mode="json"),
        "trajectory": spec.model_dump(mode="json"),
        "trajectory_files": _spec_file_hash(trajectory, getattr(spec, "file", None)),
        "scale": scale,
        "rate": rate,
        "steps": steps,
        "parameters": parameter_set,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def _spec_file_hash(trajectory: str, waypoint_file: str | None = None) -> str:
    """Hash the files a spec reads (a CSV it points at may change without the spec changing)."""
    from darc_cli.trajectories import trajectories_dir

    digest = hashlib.sha256()

    def add(path: Path) -> None:
        # only regular files: a folder or a FIFO named *.csv beside the spec is not data (and could block)
        if path.is_file():
            try:
                digest.update(path.read_bytes())
            except OSError:  # unreadable: not what this spec reads (the spec's own reads would have failed)
                digest.update(b"unreadable:" + str(path).encode())

    if waypoint_file is not None:  # may live outside the spec's folder
        add(Path(waypoint_file))
    for candidate in (Path(trajectory), trajectories_dir() / f"{trajectory}.toml"):
        if candidate.is_file():
            add(candidate)
            for csv in sorted(candidate.parent.glob("*.csv")):
                add(csv)
            break
    return digest.hexdigest()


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
    """``q_d, q̇_d, q̈_d, Y_d, F_nom,d`` at ``rate`` over ``duration`` (raises :class:`DarcError` if infeasible)."""
    spec = load_trajectory_spec(trajectory)
    traj, s = reference_for(robot, trajectory, scale, spec)
    check_resolution(spec, rate)
    steps = _steps(duration, rate, len(parameter_names(parameter_set, list(robot.model.names[1:]))))
    key = _key(robot, trajectory, spec, s, rate, steps, parameter_set)
    if use_cache and key in _MEMORY:
        return _MEMORY[key]
    folder = cache_dir() if use_cache else None
    path = None if folder is None else folder / f"{key}.npz"
    if path is not None and path.exists():
        try:
            desired = _frozen(_load(path))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            desired = None
            try:
                path.unlink(missing_ok=True)  # a damaged cache entry is recomputed, never trusted
            except OSError:  # a read-only cache: recompute, leave it
                pass
        if desired is not None:
            _MEMORY[key] = desired
            try:
                os.utime(path)  # recently used: kept longest by _prune
            except OSError:
                pass
            return desired
    samples = traj.sample(np.arange(steps) / rate)
    unresolved = unresolved_motion(traj, samples)
    if unresolved is not None:
        raise DarcError(
            f"trajectory '{spec.name}' is not resolved at {rate:g} Hz: {unresolved}",
            "raise the control rate or slow that part of the path",
        )
    desired, bad = compute_desired(robot, samples, parameter_set)
    if bad is not None:
        raise DarcError(
            bad.message(spec.name, robot.name),
            "shrink or slow the path (its spec, or robots.<name>.scale), or choose another robot or home pose",
        )
    if use_cache:
        _MEMORY[key] = _frozen(desired)
    if path is not None:
        try:
            _save(path, desired)
            _prune(path.parent, keep=path)
        except OSError:  # a read-only or full disk costs the next run a recomputation, nothing else
            pass
    return desired


#: bytes held per reference sample: the samples, q_d and its rates, F_nom,d, and Y_d (per θ) with temporaries
_BYTES_PER_SAMPLE, _BYTES_PER_THETA = 8 * 120, 8 * 12


def _steps(duration: float, rate: float, n_theta: int) -> int:
    """Samples of a reference of ``duration`` at ``rate``; refused before allocating if they would not fit.

    Half of this machine's memory is the limit (``simulate`` checks its larger trace
    buffers the same way before it gets here).
    """
    if not (isinstance(rate, int | float) and math.isfinite(rate) and rate > 0):
        raise DarcError(f"control rate {rate!r} Hz must be a finite number > 0", "e.g. 1000 Hz")
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= 0):
        raise DarcError(f"duration {duration!r} s must be a finite number >= 0", "give the run's length in seconds")
    samples = duration * rate
    need = samples * (_BYTES_PER_SAMPLE + _BYTES_PER_THETA * n_theta)
    have = _memory()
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
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _frozen(desired: DesiredTrajectory) -> DesiredTrajectory:
    """Cached references are shared by every run: make their arrays read-only."""
    for f in fields(desired):
        value = getattr(desired, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return desired


def _save(path: Path, desired: DesiredTrajectory) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # A private temporary name: parallel runs of a sweep may write the same entry at once.
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp.npz")
    arrays = {f.name: getattr(desired, f.name) for f in fields(desired)}
    arrays["parameter_names"] = np.array(desired.parameter_names)
    np.savez(tmp, **arrays)
    tmp.replace(path)  # atomic: a concurrent reader never sees half a file


def _load(path: Path) -> DesiredTrajectory:
    with np.load(path) as z:
        values = {f.name: z[f.name] for f in fields(DesiredTrajectory)}
    values["parameter_set"] = str(values["parameter_set"])
    values["parameter_names"] = tuple(str(x) for x in values["parameter_names"])
    desired = DesiredTrajectory(**values)
    rows = {v.shape[0] if v.ndim else -1 for v in values.values() if isinstance(v, np.ndarray)}
    if rows != {desired.steps} or desired.Y_d.shape[1:] != (6, len(desired.parameter_names)):
        raise ValueError(f"{path.name}: inconsistent array shapes")  # a damaged or foreign entry
    return desired


def compute_desired(
    robot: Robot, samples: Samples, parameter_set: str, *, margin: float | None = None
) -> tuple[DesiredTrajectory, Infeasible | None]:
    """One pass over the samples: IK, joint rates, regressor; the first infeasibility found, if any.

    On an infeasible sample the arrays after it are left zero and the pass stops.
    """
    if parameter_set not in PARAMETER_SETS:
        raise DarcError(f"unknown parameter set '{parameter_set}'", f"choose one of: {', '.join(PARAMETER_SETS)}")
    ts = TaskSpaceModel(robot)
    margin = robot.spec.limit_margin if margin is None else margin
    lo, hi, vmax = robot.q_min + margin, robot.q_max - margin, robot.v_max
    names = tuple(parameter_names(parameter_set, list(robot.model.names[1:])))
    n_theta = len(names)
    N = samples.t.size
    xd_dot = np.hstack((samples.v, samples.w))
    xd_ddot = np.hstack((samples.a, samples.dw))
    q_d = np.zeros((N, 6))
    qd_dot = np.zeros((N, 6))
    qd_ddot = np.zeros((N, 6))
    Y_d = np.zeros((N, 6, n_theta))
    F_nom = np.zeros((N, 6))
    sig = np.zeros(N)
    seed = robot.q_home.copy()
    bad: Infeasible | None = None
    dt = float(samples.t[1] - samples.t[0]) if N > 1 else 0.0
    for k in range(N):
        p_k, R_k = samples.p[k], samples.R[k]
        result = ts.ik(p_k, R_k, seed, tol=1e-11, max_iter=100)

        def fail(reason: str, p_k: np.ndarray = p_k, R_k: np.ndarray = R_k, k: int = k) -> Infeasible:
            return Infeasible(float(samples.t[k]), p_k.copy(), pin.rpy.matrixToRpy(R_k), reason)

        if not result.success:
            residual = f"{result.position_error * 1e3:.2f} mm, {result.rotation_error * 1e3:.2f} mrad"
            bad = fail(f"out of reach (IK residual {residual})")
            break
        q = result.q
        if k > 0 and np.max(np.abs(q - q_d[k - 1])) > BRANCH_JUMP:
            j = int(np.argmax(np.abs(q - q_d[k - 1])))
            bad = fail(f"IK changed branch (joint {j + 1} jumps {q[j] - q_d[k - 1][j]:+.3f} rad in one sample)")
            break
        out = np.flatnonzero((q < lo) | (q > hi))
        if out.size:
            j = int(out[0])
            bad = fail(
                f"joint {j + 1} at {q[j]:.3f} rad passes its limit [{robot.q_min[j]:.3f}, {robot.q_max[j]:.3f}]"
                f" with margin {margin} rad"
            )
            break
        J = ts.jacobian(q)
        sig[k] = singularity_measures(J).sigma_min
        if sig[k] < robot.spec.singular_threshold:
            bad = fail(f"too close to a singularity (σ_min(J) = {sig[k]:.2e} < {robot.spec.singular_threshold})")
            break
        v = np.linalg.solve(J, xd_dot[k])
        over = np.flatnonzero(np.abs(v) > vmax)
        if over.size:
            j = int(over[0])
            over_by = 100.0 * (abs(v[j]) / vmax[j] - 1.0)
            bad = fail(f"joint {j + 1} needs {abs(v[j]):.4g} rad/s, {over_by:.2g} % above its limit "
                       f"{vmax[j]:.4g} rad/s")
            break
        a = np.linalg.solve(J, xd_ddot[k] - ts.jdot_qdot(q, v))
        q_d[k], qd_dot[k], qd_ddot[k] = q, v, a
        seed = q + v * dt  # predictor keeps IK on the branch and saves iterations
    if bad is None:
        _model_terms(robot, q_d, qd_dot, qd_ddot, dt, parameter_set, Y_d, F_nom)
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


def _model_terms(
    robot: Robot,
    q_d: np.ndarray,
    qd_dot: np.ndarray,
    qd_ddot: np.ndarray,
    dt: float,
    parameter_set: str,
    Y_d: np.ndarray,
    F_nom: np.ndarray,
) -> None:
    """``Y_d`` and ``F_nom,d`` at the middle of each hold interval, into the given arrays.

    The torque computed at ``t_k`` is held over ``[t_k, t_k + dt)`` (ZOH), so the
    model terms are evaluated at ``t_k + dt/2``: the hold then matches the
    interval's average demand to second order. The midpoint state is the Taylor
    expansion ``q_d + q̇_d dt/2 + q̈_d dt²/8`` with rates and accelerations averaged
    over the interval. Measured on ur5 ``nominal``/``circle``: RMS tracking error of the
    model-based controllers 1.25 µm at ``t_k``, 0.55 µm at the midpoint.
    """
    ts = TaskSpaceModel(robot)
    v_s = robot.spec.friction.v_s
    v_next = np.vstack((qd_dot[1:], qd_dot[-1:]))
    a_next = np.vstack((qd_ddot[1:], qd_ddot[-1:]))
    q_mid = q_d + qd_dot * (0.5 * dt) + qd_ddot * (0.125 * dt * dt)
    v_mid = 0.5 * (qd_dot + v_next)
    a_mid = 0.5 * (qd_ddot + a_next)
    for k in range(q_d.shape[0]):
        q, v, a = q_mid[k], v_mid[k], a_mid[k]
        JT = ts.jacobian(q).T
        F_nom[k] = np.linalg.solve(JT, ts.rnea(q, v, a))
        Y_d[k] = np.linalg.solve(JT, ts.Y_theta(q, v, a, parameter_set, v_s))  # Y_x of Eq. 1, J⁻ᵀ Y_θ


#: the excitation diagnostic's result (DESIGN.md §8), kept under its old name
Excitation = Identifiability


def excitation(desired: DesiredTrajectory, widths: np.ndarray | None = None) -> Identifiability:
    """Excitation diagnostic (DESIGN.md §8): which parameters and combinations can converge on this path?

    ``W = ∫ Y_dᵀ Y_d dt`` with each parameter scaled by ``widths`` (its bound width
    ``θ_max − θ_min``; unscaled when None). Per parameter it reports the information
    left once the others are estimated too (``1/[W⁻¹]ᵢᵢ``), not the diagonal entry, which
    cannot see a parameter that is a combination of better-excited ones; the barely
    excited combinations are named from the weakest eigenvectors
    (:func:`darc_cli.identification.identifiability`).
    """
    dt = float(desired.t[1] - desired.t[0]) if desired.steps > 1 else 1.0
    scale = np.ones(len(desired.parameter_names)) if widths is None else np.asarray(widths, dtype=float)
    return identifiability(desired.Y_d, dt, desired.parameter_names, scale)
