"""Identifiability of θ on a path, predicted convergence, and the batch least-squares reference (docs/design.md §8).

Three questions about the adapted parameters θ (docs/design.md §2) and a reference:

1. **Which parameters can converge?** With ``W = ∫ Y_dᵀ Y_d dt`` in *scaled* units
   (each parameter divided by its bound width ``θ_max − θ_min``, so a kilogram and a
   kg·m² weigh alike), the information a parameter carries *once the others are
   estimated too* is ``1 / [W⁻¹]ᵢᵢ``; alone it would have ``Wᵢᵢ``. Their ratio is 1
   for a parameter uncorrelated with the rest and 0 for one that is a combination of
   the others: the diagonal of ``W`` (the old diagnostic) cannot see that. The
   parameter combinations the path does not excite are the weakest eigenvectors of
   ``W``, named in words (:attr:`Identifiability.combinations`).
2. **How fast?** DARC's adaptation ``θ̂̇ = Γ Y_dᵀ s`` with the quasi-static sliding
   variable ``s ≈ K_eff⁻¹ Y_d θ̃`` (``M_x ṡ = −(K_eff + C_x) s + Y_d θ̃``, ``θ̃ = θ − θ̂``,
   ``K_eff = K + h²/4ε`` the linear plus robust gain of §3) is the linear law
   ``θ̃̇ = −Γ Y_dᵀ K_eff⁻¹ Y_d θ̃``: docs/design.md §8's ``θ̃̇ ≈ −Γ Y_dᵀ Y_d θ̃`` with the
   feedback gain that turns a force into a sliding velocity made explicit. Averaged over
   the path (``A = W_K / T``) it converges along the eigenvectors of ``Γ^{1/2} A Γ^{1/2}``;
   projected on parameter ``i`` its mean time constant is ``[(Γ^{1/2} A Γ^{1/2})⁻¹]ᵢᵢ =
   [A⁻¹]ᵢᵢ / Γᵢ`` (:func:`predict_convergence`, which also integrates the time-varying
   linear law from a known initial error to predict when each estimate settles).
3. **What is the best any estimator could do on a run's data?** Batch least squares of
   ``τ − τ_nom(q, q̇, q̈) = Y_θ(q, q̇, q̈) θ`` on the recorded plant state and applied
   torques (:func:`identify`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from darc_cli.control.robust import robust_gains
from darc_cli.errors import DarcError
from darc_cli.reference import DesiredTrajectory
from darc_cli.robot import Robot
from darc_cli.taskspace import TaskSpaceModel, parameter_names

__all__ = [
    "Combination",
    "Identifiability",
    "LeastSquares",
    "Prediction",
    "default_bounds",
    "describe_combination",
    "excitation",
    "excitation_groups",
    "identifiability",
    "identifiability_of",
    "identify",
    "information_matrix",
    "predict_convergence",
    "robot_prediction",
    "settle_time",
    "settle_times",
]

#: a parameter whose joint information is below this fraction of the best parameter's is poorly excited
POOR = 1e-3
#: an eigen-direction of W below this fraction of the largest eigenvalue is "barely excited"
WEAK = 1e-4
#: an eigen-direction, or a parameter's joint information, at or below this fraction of the largest is
#: "not excited at all": the path carries no information on it (only round-off)
UNEXCITED = 1e-9
#: the three groups of :func:`excitation_groups`, best excited first
GROUPS = ("excited", "barely excited", "not excited")
#: a parameter keeping less than this share of its own information once the others are estimated is
#: named as correlated (most of what the path tells about it is shared with other parameters)
CORRELATED = 0.05
#: coefficients smaller than this (relative to the largest) are left out of a combination's words
TERM = 0.1


@dataclass(frozen=True)
class Combination:
    """A direction ``v`` (unit, scaled units) of θ that the path barely excites: ``vᵀ(θ/w)`` is hardly observed."""

    eigenvalue: float  # of the scaled W
    relative: float  # eigenvalue / largest eigenvalue
    vector: np.ndarray  # unit, in scaled units (θᵢ / wᵢ)
    text: str  # e.g. "payload.mc_y + 0.80 payload.mc_z"


@dataclass(frozen=True)
class Identifiability:
    """How well a path excites θ (docs/design.md §8), all in scaled units (θᵢ / bound width wᵢ)."""

    names: tuple[str, ...]
    widths: np.ndarray  # wᵢ = θ_max,i − θ_min,i (the scaling)
    W: np.ndarray  # ∫ Y_sᵀ Y_s dt, Y_s = Y diag(w)
    eigenvalues: np.ndarray  # of W, largest first
    condition: float  # λ_max / λ_min (inf when W is singular)
    alone: np.ndarray  # Wᵢᵢ: information on θᵢ if every other parameter were known
    joint: np.ndarray  # 1 / [W⁻¹]ᵢᵢ: information on θᵢ once the others are estimated too
    ratio: np.ndarray  # joint / alone ∈ [0, 1]
    relative: np.ndarray  # joint / max(alone): how excited, against the best-excited parameter
    poorly_excited: tuple[str, ...]  # relative < POOR
    correlated: tuple[str, ...]  # ratio < CORRELATED (and not already poorly excited)
    combinations: tuple[Combination, ...]  # eigen-directions with relative eigenvalue < WEAK, weakest first
    duration: float  # s, the path's length (W / duration is the average information rate)

    @property
    def singular_values(self) -> np.ndarray:
        """W is symmetric positive semi-definite: its singular values are its eigenvalues."""
        return self.eigenvalues

    @property
    def sigma_min(self) -> float:
        return float(self.eigenvalues[-1]) if self.eigenvalues.size else 0.0

    @property
    def per_parameter(self) -> np.ndarray:
        """Joint information of each parameter relative to the best-excited one (:attr:`relative`)."""
        return self.relative

    @property
    def persistently_exciting(self) -> bool:
        """Every direction of θ is excited (no weak combination, no poorly excited parameter)."""
        return not self.combinations and not self.poorly_excited

    def table(self) -> dict[str, dict[str, float]]:
        return {
            n: {"joint": float(j), "alone": float(a), "ratio": float(r), "relative": float(rel)}
            for n, j, a, r, rel in zip(self.names, self.joint, self.alone, self.ratio, self.relative, strict=True)
        }


def default_bounds(robot: Robot, parameter_set: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The robot TOML's ``(θ_min, θ_max, θ_nominal, Γ)`` of a parameter set (what a run defaults to)."""
    parts = []
    if "payload" in parameter_set:
        parts.append(robot.spec.payload)
    if "friction" in parameter_set:
        parts.append(robot.spec.friction_parameters)
    if not parts:
        raise DarcError(f"unknown parameter set '{parameter_set}'", "choose payload, friction or payload+friction")
    out = [np.array([x for part in parts for x in getattr(part, key)], dtype=float)
           for key in ("min", "max", "nominal", "gamma")]
    return out[0], out[1], out[2], out[3]


def information_matrix(Y: np.ndarray, dt: float | np.ndarray, widths: np.ndarray | None = None,
                       weight: np.ndarray | None = None) -> np.ndarray:
    """``∫ Yᵀ diag(weight) Y dt`` for a stack ``Y`` (N, rows, p), in units scaled by ``widths``.

    ``dt`` is the sample spacing (or one weight per sample); ``weight`` (N, rows) weighs
    each row (e.g. ``1/K_eff``); ``widths`` (p,) scales column ``i`` by ``wᵢ``.
    """
    Y = np.asarray(Y, dtype=float)
    n, rows, p = Y.shape
    Ys = Y if widths is None else Y * np.asarray(widths, dtype=float)[None, None, :]
    dts = np.broadcast_to(np.asarray(dt, dtype=float), (n,))
    factor = np.broadcast_to(dts[:, None], (n, rows))
    if weight is not None:
        factor = factor * np.asarray(weight, dtype=float)
    flat = Ys.reshape(n * rows, p)
    return flat.T @ (flat * factor.reshape(n * rows, 1))


def describe_combination(vector: np.ndarray, names: tuple[str, ...]) -> str:
    """A unit direction in words: the largest coefficient made 1, terms below :data:`TERM` dropped."""
    k = int(np.argmax(np.abs(vector)))
    v = vector / vector[k]
    terms = []
    rest = [i for i in np.argsort(-np.abs(v), kind="stable") if i != k]
    for i in [k, *rest]:
        c = float(v[i])
        if abs(c) < TERM:
            break
        mag = "" if abs(abs(c) - 1.0) < 5e-3 else f"{abs(c):.2f} "
        sign = "−" if c < 0 else "+"
        terms.append((sign, f"{mag}{names[i]}"))
    text = terms[0][1] if terms[0][0] == "+" else f"−{terms[0][1]}"
    return text + "".join(f" {s} {t}" for s, t in terms[1:])


def _joint_information(eig: np.ndarray, vecs: np.ndarray, floor: float) -> np.ndarray:
    """``1/[W⁻¹]ᵢᵢ`` with directions at or below ``floor`` counted as unobserved (infinite variance)."""
    observed = eig > floor
    inv_diag = np.zeros(vecs.shape[0])
    inv_diag += (vecs[:, observed] ** 2) @ (1.0 / eig[observed])
    unobserved = (vecs[:, ~observed] ** 2).sum(axis=1) > 1e-12
    with np.errstate(divide="ignore"):
        joint = np.where(unobserved | (inv_diag <= 0), 0.0, 1.0 / np.where(inv_diag > 0, inv_diag, 1.0))
    return joint


def identifiability(Y: np.ndarray, dt: float, names: tuple[str, ...], widths: np.ndarray) -> Identifiability:
    """The diagnostic of docs/design.md §8 for a regressor stack ``Y`` (N, rows, p) sampled every ``dt``."""
    widths = _checked_widths(widths, names)
    return identifiability_of(information_matrix(Y, dt, widths), names, widths, float(Y.shape[0] * dt))


def _checked_widths(widths: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    widths = np.asarray(widths, dtype=float)
    if widths.shape != (len(names),) or np.any(widths <= 0):
        raise DarcError("parameter bound widths must be > 0, one per parameter", "fix theta_min/theta_max")
    return widths


def identifiability_of(W: np.ndarray, names: tuple[str, ...], widths: np.ndarray, duration: float) -> Identifiability:
    """The diagnostic of an information matrix ``W`` already scaled by ``widths`` (summed block by block for a
    reference too long to hold whole), over a path of ``duration`` s."""
    widths = _checked_widths(widths, names)
    W = 0.5 * (W + W.T)
    eig, vecs = np.linalg.eigh(W)
    order = np.argsort(eig)[::-1]
    eig, vecs = np.clip(eig[order], 0.0, None), vecs[:, order]
    top = float(eig[0]) if eig.size else 0.0
    floor = 1e-13 * top  # round-off of a p×p eigen-decomposition
    alone = np.diag(W).copy()
    joint = _joint_information(eig, vecs, floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(alone > 0, np.minimum(joint / alone, 1.0), 0.0)
        relative = joint / alone.max() if alone.max() > 0 else np.zeros_like(joint)
    poor = tuple(n for n, r in zip(names, relative, strict=True) if r < POOR)
    correlated = tuple(n for n, r, rel in zip(names, ratio, relative, strict=True) if r < CORRELATED and rel >= POOR)
    combos = []
    for j in range(eig.size - 1, -1, -1):  # weakest first
        rel = float(eig[j] / top) if top > 0 else 0.0
        if rel >= WEAK:
            break
        combos.append(Combination(float(eig[j]), rel, vecs[:, j].copy(), describe_combination(vecs[:, j], names)))
    cond = float(eig[0] / eig[-1]) if eig.size and eig[-1] > floor else float("inf")
    return Identifiability(
        names=tuple(names), widths=widths, W=W, eigenvalues=eig, condition=cond, alone=alone, joint=joint,
        ratio=ratio, relative=relative, poorly_excited=poor, correlated=correlated, combinations=tuple(combos),
        duration=duration,
    )


def excitation_groups(ex: Identifiability) -> dict[str, tuple[str, ...]]:
    """Each parameter in one of :data:`GROUPS` by its joint information against the best-excited one
    (:attr:`Identifiability.relative`): ``excited`` at or above :data:`POOR`, ``not excited`` at or below
    :data:`UNEXCITED` (the path tells nothing about it: its estimate cannot move towards the truth), ``barely
    excited`` between (it converges slowly, if at all). ``barely`` and ``not`` together are
    :attr:`Identifiability.poorly_excited`."""
    out: dict[str, list[str]] = {g: [] for g in GROUPS}
    for name, rel in zip(ex.names, ex.relative, strict=True):
        out["excited" if rel >= POOR else "not excited" if rel <= UNEXCITED else "barely excited"].append(name)
    return {g: tuple(names) for g, names in out.items()}


def excitation(desired: DesiredTrajectory, widths: np.ndarray | None = None) -> Identifiability:
    """Excitation diagnostic (docs/design.md §8): which parameters and combinations can converge on this path?

    ``W = ∫ Y_dᵀ Y_d dt`` with each parameter scaled by ``widths`` (its bound width
    ``θ_max − θ_min``; unscaled when None). Per parameter it reports the information
    left once the others are estimated too (``1/[W⁻¹]ᵢᵢ``), not the diagonal entry, which
    cannot see a parameter that is a combination of better-excited ones; the barely
    excited combinations are named from the weakest eigenvectors
    (:func:`identifiability`).
    """
    dt = float(desired.t[1] - desired.t[0]) if desired.steps > 1 else 1.0
    scale = np.ones(len(desired.parameter_names)) if widths is None else np.asarray(widths, dtype=float)
    return identifiability(desired.Y_d, dt, desired.parameter_names, scale)


# --------------------------------------------------------------------------
# Predicted convergence (the linearized gradient law)
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Prediction:
    """The linearized adaptation ``θ̃̇ = −Γ Y_dᵀ K_eff⁻¹ Y_d θ̃`` on a path."""

    names: tuple[str, ...]
    time_constants: np.ndarray  # s, [A⁻¹]ᵢᵢ / Γᵢ with A = W_K / T (inf: never converges)
    rates: np.ndarray  # 1/s, eigenvalues of Γ^{1/2} A Γ^{1/2}, slowest last
    t: np.ndarray  # s, the prediction's grid
    error: np.ndarray  # (len(t), p) predicted θ̂ − θ (projection ignored), from the given initial error
    settle: dict[float, dict[str, float | None]]  # tolerance → parameter → predicted settle time (None: never)


def predict_convergence(
    Y_d: np.ndarray,
    dt: float,
    names: tuple[str, ...],
    gamma: np.ndarray,
    K_eff: np.ndarray,
    theta_error0: np.ndarray | None = None,
    scale: np.ndarray | None = None,
    tolerances: tuple[float, ...] = (0.02, 0.05, 0.10),
    block: float = 0.01,
    error_bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> Prediction:
    """Time constants of the linearized law and, from ``theta_error0 = θ̂(0) − θ``, the predicted settle times.

    ``K_eff`` (N, 6) is the feedback gain per row and sample (``K + h²/4ε``; the
    ``k_e‖e‖²`` term vanishes as ``e → 0``). The time-varying law is integrated exactly
    over blocks of ``block`` seconds (matrix exponential of the block's mean). A
    parameter settles at tolerance ``x`` when ``|θ̂ᵢ − θᵢ| ≤ x·scaleᵢ`` from then to the
    end of the path (the same window rule as the measured metric,
    :func:`darc_cli.metrics.convergence_metrics`). ``error_bounds = (θ_min − θ, θ_max − θ)``
    applies the projection to the predicted error after each block.
    """
    from scipy.linalg import expm

    Y_d = np.asarray(Y_d, dtype=float)
    n, _, p = Y_d.shape
    gamma = np.asarray(gamma, dtype=float)
    weight = 1.0 / np.asarray(K_eff, dtype=float)
    T = n * dt
    A = information_matrix(Y_d, dt, None, weight) / T
    A = 0.5 * (A + A.T)
    g = np.sqrt(gamma)
    G = g[:, None] * A * g[None, :]
    rates = np.sort(np.clip(np.linalg.eigvalsh(G), 0.0, None))[::-1]
    taus = np.full(p, np.inf)
    active = gamma > 0
    if np.any(active):
        eig, vecs = np.linalg.eigh(G[np.ix_(active, active)])
        floor = 1e-12 * max(float(eig.max()), 1e-300)
        ok = eig > floor
        inv_diag = (vecs[:, ok] ** 2) @ (1.0 / eig[ok])
        lost = (vecs[:, ~ok] ** 2).sum(axis=1) > 1e-12
        taus[active] = np.where(lost, np.inf, inv_diag)
    if theta_error0 is None:
        return Prediction(tuple(names), taus, rates, np.zeros(0), np.zeros((0, p)), {})
    per = max(1, round(block / dt))
    blocks = n // per
    rows_b = per * Y_d.shape[1]
    Yb = Y_d[: blocks * per].reshape(blocks, rows_b, p)
    wb = (weight[: blocks * per] * dt).reshape(blocks, rows_b, 1)
    Ab = np.einsum("bri,brj->bij", Yb, Yb * wb)  # each block's ∫ Y_dᵀ K_eff⁻¹ Y_d dt
    steps = expm(-(gamma[None, :, None] * Ab))  # one stacked call: the block's exact flow
    err = np.asarray(theta_error0, dtype=float).copy()
    lo_e = None if error_bounds is None else np.asarray(error_bounds[0], dtype=float)
    hi_e = None if error_bounds is None else np.asarray(error_bounds[1], dtype=float)
    errs = [err.copy()]
    for b in range(blocks):
        err = steps[b] @ err
        if lo_e is not None:  # the projection: θ̂ stays in its bounds, so θ̂ − θ in [θ_min − θ, θ_max − θ]
            err = np.minimum(np.maximum(err, lo_e), hi_e)
        errs.append(err.copy())
    ts = list(np.arange(blocks + 1) * per * dt)
    t = np.array(ts)
    error = np.array(errs)
    ref = np.ones(p) if scale is None else np.asarray(scale, dtype=float)
    settle = {tol: settle_times(t, np.abs(error) / ref[None, :], tol, names) for tol in tolerances}
    return Prediction(tuple(names), taus, rates, t, error, settle)


def robot_prediction(robot: Robot, desired: DesiredTrajectory, theta_error0: np.ndarray | None = None,
                     scale: np.ndarray | None = None, gamma: np.ndarray | None = None,
                     theta_min: np.ndarray | None = None, theta_max: np.ndarray | None = None,
                     K: np.ndarray | None = None, epsilon: np.ndarray | None = None,
                     delta_d: np.ndarray | None = None, theta: np.ndarray | None = None,
                     tolerances: tuple[float, ...] = (0.02, 0.05, 0.10)) -> Prediction:
    """:func:`predict_convergence` with DARC's gains: the robot TOML's defaults for what is not given.

    ``K_eff = K + h²/4ε`` per row and sample, from the same :func:`~darc_cli.control.robust.robust_gains`
    the controller uses; with the truth ``theta`` the prediction keeps θ̂ inside the bounds (projection).
    """
    lo, hi, _, g = default_bounds(robot, desired.parameter_set)
    c = robot.spec.controller
    lo = lo if theta_min is None else np.asarray(theta_min, dtype=float)
    hi = hi if theta_max is None else np.asarray(theta_max, dtype=float)
    g = g if gamma is None else np.asarray(gamma, dtype=float)
    K = np.array(c.K, dtype=float) if K is None else np.asarray(K, dtype=float)
    eps = np.array(c.epsilon, dtype=float) if epsilon is None else np.asarray(epsilon, dtype=float)
    dd = np.array(c.delta_d, dtype=float) if delta_d is None else np.asarray(delta_d, dtype=float)
    k_s2, _ = robust_gains(desired.Y_d, lo, hi, dd, eps)
    dt = float(desired.t[1] - desired.t[0]) if desired.steps > 1 else 1.0
    bounds = None
    if theta_error0 is not None and theta is not None:
        bounds = (lo - theta, hi - theta)
    return predict_convergence(desired.Y_d, dt, desired.parameter_names, g, K[None, :] + k_s2, theta_error0, scale,
                               error_bounds=bounds, tolerances=tolerances)


def settle_times(t: np.ndarray, rel_error: np.ndarray, tol: float, names: tuple[str, ...],
                 min_window: float = 0.0) -> dict[str, float | None]:
    """Per column, the first time after which ``rel_error ≤ tol`` until the end (None: not for ``min_window``)."""
    out: dict[str, float | None] = {}
    end = float(t[-1]) if t.size else 0.0
    for i, name in enumerate(names):
        outside = np.flatnonzero(~(rel_error[:, i] <= tol))  # a NaN error (a diverged estimate) is outside
        if outside.size == 0:
            start: float | None = float(t[0])
        elif outside[-1] + 1 < t.size:
            start = float(t[outside[-1] + 1])
        else:
            start = None
        out[name] = settle_time(start, end, min_window)
    return out


#: a run that goes on for the window to within this share of it has gone on for it: a tie must not be decided by
#: the last bit of a clock (a host's accumulated time, another CPU's rounding)
WINDOW_RTOL = 1e-9


def settle_time(start: float | None, end: float, min_window: float) -> float | None:
    """``start`` (the time from which the error stays within tolerance; None: the last step is outside)
    when the run goes on for at least ``min_window`` after it (to within :data:`WINDOW_RTOL`), else None."""
    return start if start is not None and end - start >= min_window * (1.0 - WINDOW_RTOL) else None


# --------------------------------------------------------------------------
# Batch least squares on a run's data
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class LeastSquares:
    """``θ_LS = argmin Σ ‖Y_θ(q, q̇, q̈) θ − (τ − τ_nom)‖²`` over a run's recorded samples."""

    names: tuple[str, ...]
    theta: np.ndarray
    residual_rms: float  # N·m, per row
    condition: float  # of the scaled information matrix of the data
    samples: int
    acceleration: str  # how q̈ was obtained


def identify(robot: Robot, parameter_set: str, t: np.ndarray, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
             widths: np.ndarray) -> LeastSquares:
    """Batch least squares of θ on the plant's recorded ``(q, q̇, τ)`` at consecutive control steps.

    ``q̈`` is the forward difference ``(q̇ₖ₊₁ − q̇ₖ)/dt`` of the recorded (true) joint
    velocity, paired with the interval's midpoint state ``((qₖ + qₖ₊₁)/2, (q̇ₖ + q̇ₖ₊₁)/2)``:
    the torque ``τₖ`` is held over ``[tₖ, tₖ₊₁)`` (ZOH), so this is the interval's mean
    acceleration under that very torque, second-order accurate. ``τ_nom`` is the nominal
    URDF's inverse dynamics (what the controller compensates without adapting); the
    regressor is the same ``Y_θ`` the controllers use (docs/design.md §2), evaluated on the
    *actual* state, so its Coulomb column ``tanh(q̇/v_s)`` is the plant's law exactly.
    """
    names = tuple(parameter_names(parameter_set, list(robot.model.names[1:])))
    t, q, v, tau = (np.asarray(x, dtype=float) for x in (t, q, v, tau))
    if t.size < 3:
        raise DarcError(f"the run has {t.size} recorded steps, too few to identify anything", "run it longer")
    dts = np.diff(t)
    ts = TaskSpaceModel(robot)
    v_s = robot.spec.friction.v_s
    q_mid = 0.5 * (q[1:] + q[:-1])
    v_mid = 0.5 * (v[1:] + v[:-1])
    a = np.diff(v, axis=0) / dts[:, None]
    n = a.shape[0]
    Y = np.zeros((n, 6, len(names)))
    rhs = np.zeros((n, 6))
    for k in range(n):
        Y[k] = ts.Y_theta(q_mid[k], v_mid[k], a[k], parameter_set, v_s)
        rhs[k] = tau[k] - ts.rnea(q_mid[k], v_mid[k], a[k])
    w = np.asarray(widths, dtype=float)
    A = (Y * w[None, None, :]).reshape(-1, len(names))
    b = rhs.reshape(-1)
    phi, *_ = np.linalg.lstsq(A, b, rcond=None)
    theta = phi * w
    resid = A @ phi - b
    sv = np.linalg.svd(A, compute_uv=False)
    cond = float((sv[0] / sv[-1]) ** 2) if sv[-1] > 0 else float("inf")
    how = "forward difference of the recorded plant velocity over each control period (ZOH interval)"
    return LeastSquares(names, theta, float(np.sqrt(np.mean(resid**2))), cond, n, how)
