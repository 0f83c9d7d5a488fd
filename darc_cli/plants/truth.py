"""What every plant engine shares: the true payload and θ_true, the EE wrench profile, the sensors
and the actuator chain (docs/design.md §4, §9). Engine-independent, so two engines given one config see
the same disturbance draw, the same noise and the same actuators.
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass

import numpy as np

from darc_cli import native
from darc_cli.config import DisturbanceConfig, DisturbanceSource, RunConfig, SensingConfig
from darc_cli.plants.filters import butter2, lfilter
from darc_cli.robot import Robot
from darc_cli.taskspace import Payload, payload_parameters

__all__ = [
    "TRUTH_WINDOW",
    "Actuators",
    "Draws",
    "Sensing",
    "Truth",
    "TruthWindow",
    "attached_steps",
    "column_std",
    "disturbance_profile",
    "payload_of",
    "random_streams",
    "sensing",
    "true_parameters",
]


def payload_of(cfg: RunConfig) -> Payload:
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
        pay = payload_parameters(robot.model, robot.ee_frame_id, payload_of(cfg))
        attached = attached_steps(cfg, steps)
        theta[:, :10] = attached[:, None] * pay[None, :]
        col = 10
    if any(n.startswith("fv.") for n in names):
        theta[:, col : col + 6] = cfg.plant.viscous
        theta[:, col + 6 : col + 12] = cfg.plant.coulomb
    return theta


def attached_steps(cfg: RunConfig, steps: int) -> np.ndarray:
    """Whether the payload is on at each control step (pick/place times, a zero mass is never on)."""
    t = np.arange(steps) * cfg.dt
    p = cfg.plant.payload
    on = np.ones(steps, dtype=bool) if p.pick_time is None else t >= p.pick_time - 1e-12
    if p.place_time is not None:
        on &= t < p.place_time - 1e-12
    return on & (float(p.mass or 0.0) > 0)


def random_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The disturbance and sensing streams of a run: separate, so adding noise never changes the wrench draw."""
    rng = np.random.default_rng(seed)
    rng_d, rng_s = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(2))
    return rng_d, rng_s


def _source_profile(cfg: DisturbanceSource, rate: float, steps: int, rng: np.random.Generator) -> np.ndarray:
    """The whole run's rows of one source (the windows of :class:`Truth` are tested against it)."""
    if cfg.kind != "random":
        return _deterministic(cfg, rate, 0, steps)
    t = np.arange(steps) / rate
    amp = np.array(cfg.wrench, dtype=float)
    active = t >= cfg.start - 1e-12
    if cfg.duration is not None:
        active &= t < cfg.start + cfg.duration - 1e-12
    # random: white noise through a 2nd-order Butterworth, rescaled to unit variance
    # so `wrench` is the standard deviation per axis whatever the bandwidth.
    white = rng.standard_normal((steps, 6))
    nyquist = 0.5 * rate
    b, a = butter2(min(cfg.bandwidth / nyquist, 0.99))
    colored, _ = lfilter(b, a, white, np.zeros((2, 6)))
    std = colored.std(axis=0)
    std[std == 0] = 1.0
    return active[:, None] * (colored / std) * amp[None, :]


def disturbance_profile(cfg: DisturbanceConfig, rate: float, steps: int, rng: np.random.Generator) -> np.ndarray:
    """The EE wrench ``d`` (N, 6) at each control step: ``kind``'s source plus every one of ``sources``.

    ``random`` is seeded, low-pass filtered noise: ``kind``'s draws from ``rng`` itself (as before
    sources existed, so such configs keep their bits), source ``i``'s from the ``i``-th child of
    ``rng``'s seed sequence (independent of each other and of ``kind``'s)."""
    d = _source_profile(cfg, rate, steps, rng)
    if cfg.sources:
        seeds = rng.bit_generator.seed_seq.spawn(len(cfg.sources))  # type: ignore[attr-defined]
        for src, seed in zip(cfg.sources, seeds, strict=True):
            d = d + _source_profile(src, rate, steps, np.random.default_rng(seed))
    return d


class Sensing:
    """Encoder quantization and the velocity measurement, noise drawn from the run's seed.

    Velocity: the true q̇ plus white noise, or with ``alpha`` set (``sensing.velocity_cutoff > 0``) the
    finite difference of the quantized encoder through a first-order low-pass,
    ``y_k = y_{k−1} + α ((q_m,k − q_m,k−1)/dt − y_{k−1})``, ``α = 1 − exp(−2π f_c dt)`` (the exact
    discretization of ``1/(1 + s/(2π f_c))``), plus the same noise. Its state starts at rest
    (``y = v(0)``, previous reading the first one) and ``reset`` restores that.

    The noise is either held whole (``velocity_noise``, one row per step) or drawn window by window from
    a :class:`Truth` (``truth``): ``measure(k)`` fetches the window holding ``k`` when ``k`` leaves the one
    it holds; :attr:`velocity_noise` materializes the whole array on first access.

    With the compiled module (``darc_cli._native.Sensor``, unless built under
    :func:`darc_cli.native.python_only`) ``measure`` is one call per step doing the same IEEE
    operations in the same order (the same bits; tests/test_plants_truth.py checks); the Python
    lines of :meth:`measure_python` are the reference.
    """

    def __init__(self, resolution: float, velocity_noise: np.ndarray | None = None, alpha: float | None = None,
                 dt: float = 1e-3, *, truth: Truth | None = None) -> None:
        self.resolution, self.alpha, self.dt = resolution, alpha, dt
        self._whole, self._truth = velocity_noise, truth
        #: whether any noise is added (the truth's config says; a held array: any non-zero row)
        self.noisy = bool(truth.noise_std > 0) if truth is not None else bool(np.any(velocity_noise))
        self._k0, self._n, self._noise = 0, 0, np.zeros((0, 6))
        if velocity_noise is not None:
            self._n, self._noise = velocity_noise.shape[0], velocity_noise
        ext = native.module()
        self._native = None if ext is None else ext.Sensor(float(resolution), alpha is not None,
                                                           0.0 if alpha is None else float(alpha), float(dt))
        if self._native is not None:
            if velocity_noise is not None:
                self._native.set_noise(0, np.ascontiguousarray(velocity_noise, dtype=float))
            self.measure = self._measure_native  # type: ignore[method-assign]
        #: the compiled reading ``(k, q, v) → (2, 6) array`` or ``None`` outside the noise window it holds
        #: (then :meth:`measure` fetches it); ``None`` without the module. A plant calls it directly on its
        #: hot path and falls back to :meth:`measure` on ``None``.
        self.compiled_measure = None if self._native is None else self._native.measure
        self.reset()

    @property
    def compiled(self) -> bool:
        """Whether ``measure`` runs in the compiled module."""
        return self._native is not None

    @property
    def velocity_noise(self) -> np.ndarray:
        """(steps, 6) the velocity noise of every step, held whole (materialized on first access)."""
        if self._whole is None:
            assert self._truth is not None
            self._whole = self._truth.noise_rows(0, self._truth.steps)
        return self._whole

    def quantize(self, q: np.ndarray) -> np.ndarray:
        return np.round(q / self.resolution) * self.resolution if self.resolution > 0 else q

    def readings(self, k0: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """What :meth:`measure` gave at steps ``k0, k0 + 1, …`` for the true rows ``q, v`` (n, 6), in bulk and
        to the bit (the same IEEE operations, element by element); ``None`` for the filtered estimate, whose
        state runs step by step. A streamed run's trace stores its readings this way, a block at a time."""
        if self.alpha is not None:
            return None
        with np.errstate(all="ignore"):  # a diverged state's rows: the compiled reading warns of nothing either
            return self.quantize(q), v + self._noise_rows(k0, k0 + len(q))

    def _noise_rows(self, k0: int, k1: int) -> np.ndarray:
        if self._truth is None:
            if k1 > self._n:
                raise IndexError(f"step {k1 - 1} past the held velocity noise")
            return self._noise[k0:k1]  # type: ignore[no-any-return]
        return self._truth.window_rows("noise", k0, k1)

    def _row(self, k: int) -> np.ndarray:
        i = k - self._k0
        if not 0 <= i < self._n:
            assert self._truth is not None, f"step {k} past the held velocity noise"
            w = self._truth.window_at(k)
            self._k0, self._n, self._noise = w.k0, w.noise.shape[0], w.noise
            i = k - self._k0
        return self._noise[i]  # type: ignore[no-any-return]

    def _measure_native(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`measure_python` in one compiled call (rows of a fresh array); ``None`` from it: step ``k``
        is outside the noise window it holds, which is then fetched."""
        x = self.compiled_measure(k, q, v)  # type: ignore[misc]
        if x is None:
            assert self._truth is not None, f"step {k} past the held velocity noise"
            w = self._truth.window_at(k)
            self._native.set_noise(w.k0, np.ascontiguousarray(w.noise, dtype=float))  # type: ignore[union-attr]
            x = self.compiled_measure(k, q, v)  # type: ignore[misc]
        return x[0], x[1]

    def measure(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_m, v_m)`` of step ``k`` from the true ``(q, v)`` (the compiled call when built, see the class)."""
        return self.measure_python(k, q, v)

    def measure_python(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The reference sensor model in NumPy (the filter's state is shared with the compiled one's only
        through :meth:`reset`: use one of the two per run)."""
        q_m = self.quantize(q)
        if self.alpha is None:
            return q_m, v + self._row(k)
        if self._last is not None and self._last[0] == k:  # asked twice for one step: same reading
            return self._last[1], self._last[2]
        if self._prev is None or self._y is None:
            self._prev, self._y = q_m, np.array(v, dtype=float)
        raw = (q_m - self._prev) / self.dt
        self._y = self._y + self.alpha * (raw - self._y)
        self._prev = q_m
        out = (q_m, self._y + self._row(k))
        self._last = (k, *out)
        return out

    def reset(self) -> None:
        self._prev: np.ndarray | None = None
        self._y: np.ndarray | None = None
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None
        if self._native is not None:
            self._native.reset()


def sensing(cfg: SensingConfig, steps: int, rng: np.random.Generator, dt: float = 1e-3) -> Sensing:
    noise = rng.standard_normal((steps, 6)) * cfg.velocity_noise if cfg.velocity_noise > 0 else np.zeros((steps, 6))
    alpha = 1.0 - float(np.exp(-2 * np.pi * cfg.velocity_cutoff * dt)) if cfg.velocity_cutoff > 0 else None
    return Sensing(cfg.encoder_resolution, noise, alpha, dt)


class Actuators:
    """Saturation, then an actuation delay of ``n`` control periods, then a first-order lag per joint.

    ``applied(τ_cmd,k)``: ``u_k = sat(τ_cmd,k−n)`` (a queue of τ; before ``n`` commands have arrived
    the first one, as if the arm had been held there before t = 0), then the lag
    ``τ_k = τ_{k−1} + β ∘ (u_k − τ_{k−1})``, ``β = 1 − exp(−dt/T)`` (exact for a ZOH input; ``T = 0``:
    ``β = 1``, no lag), starting at ``τ_{−1} = u_0``. ``τ_k`` is held over ``[t_k, t_k+1)``.
    """

    def __init__(self, tau_max: np.ndarray, saturation: bool, delay_steps: int, lag: np.ndarray, dt: float) -> None:
        self.tau_max = tau_max
        self.saturation = saturation
        self.delay_steps = delay_steps
        lag = np.asarray(lag, dtype=float)
        self.beta = np.where(lag > 0, 1.0 - np.exp(-dt / np.where(lag > 0, lag, 1.0)), 1.0)
        self.lagging = bool(np.any(lag > 0))
        self.reset()

    @property
    def active(self) -> bool:
        """Whether the applied torque can differ from the saturated command."""
        return self.delay_steps > 0 or self.lagging

    def reset(self) -> None:
        self._queue: deque[np.ndarray] = deque()
        self._tau: np.ndarray | None = None

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        """Actuator limits: ``(clipped τ, whether any joint saturated)``."""
        # count_nonzero: half the cost of .all() on a 6-vector, and this runs every step
        if not self.saturation or not np.count_nonzero(np.abs(tau) > self.tau_max):
            return tau, False
        return np.minimum(np.maximum(tau, -self.tau_max), self.tau_max), True

    def __call__(self, tau_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        u, sat = self.saturate(tau_cmd)
        if self.delay_steps:
            queue = self._queue
            if not queue:
                queue.extend(np.array(u, dtype=float) for _ in range(self.delay_steps))
            queue.append(np.array(u, dtype=float))
            u = queue.popleft()
        if self.lagging:
            prev = u if self._tau is None else self._tau
            u = prev + self.beta * (u - prev)
            self._tau = u
        return u, sat


# --------------------------------------------------------------------------
# The truth profiles by window (a run of any length in bounded memory)
# --------------------------------------------------------------------------

#: steps per truth window (aligned to step 0): a plant refetches its rows this often (the compiled
#: step is rebuilt per window, ≈ 0.7 ms: 0.04 µs per step at this size)
TRUTH_WINDOW = 16384
#: a random stream keeps its generator and filter state every this many steps (a backward seek
#: regenerates at most this many rows)
CHECKPOINT = 16 * TRUTH_WINDOW


def _deterministic(cfg: DisturbanceSource, rate: float, k0: int, k1: int) -> np.ndarray:
    """Rows ``[k0, k1)`` of :func:`_source_profile` for the kinds that draw nothing (pointwise in t)."""
    t = np.arange(k0, k1) / rate
    n = k1 - k0
    amp = np.array(cfg.wrench, dtype=float)
    if cfg.kind == "none":
        return np.zeros((n, 6))
    if cfg.kind == "constant":
        return np.tile(amp, (n, 1))
    active = t >= cfg.start - 1e-12
    if cfg.duration is not None:
        active &= t < cfg.start + cfg.duration - 1e-12
    if cfg.kind == "step":
        return active[:, None] * amp[None, :]
    if cfg.kind == "impulse":
        width = cfg.duration if cfg.duration is not None else 1.0 / rate
        pulse = (t >= cfg.start - 1e-12) & (t < cfg.start + max(width, 1.0 / rate) - 1e-12)
        return pulse[:, None] * amp[None, :]
    phase = 2 * np.pi * cfg.frequency * (t - cfg.start)  # sine
    return (active * np.sin(phase))[:, None] * amp[None, :]


class Draws:
    """A generator's ``standard_normal((steps, 6))``, optionally through a filter, row blocks on demand.

    The same generator consumed in the same order gives the same numbers in chunks, and ``lfilter``
    with its state carried (``zi``) the same output as over the whole (tests/test_window.py checks
    both). The generator and filter state are kept every :data:`CHECKPOINT` steps, so a backward
    seek regenerates from the last checkpoint before it.
    """

    def __init__(self, rng: np.random.Generator, steps: int, ba: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.steps, self.ba = steps, ba
        self._checkpoints: dict[int, tuple[np.random.Generator, np.ndarray | None]] = {}
        self._zi0 = None if ba is None else np.zeros((max(len(ba[0]), len(ba[1])) - 1, 6))
        self._checkpoints[0] = (copy.deepcopy(rng), None if self._zi0 is None else self._zi0.copy())
        self._seek_to(0)

    def _seek_to(self, k: int) -> None:
        start = max(c for c in self._checkpoints if c <= k)
        rng, zi = self._checkpoints[start]
        self._rng, self._zi, self._pos = copy.deepcopy(rng), None if zi is None else zi.copy(), start
        while self._pos < k:
            self._draw(min(k - self._pos, TRUTH_WINDOW))

    def _draw(self, n: int) -> np.ndarray:
        pos = self._pos
        x = self._rng.standard_normal((n, 6))
        if self.ba is not None:
            x, self._zi = lfilter(self.ba[0], self.ba[1], x, self._zi)
        self._pos = pos + n
        # a checkpoint where a window of rows starts (draws are made window by window from 0)
        if self._pos % CHECKPOINT == 0 and self._pos not in self._checkpoints and self._pos < self.steps:
            self._checkpoints[self._pos] = (copy.deepcopy(self._rng), None if self._zi is None else self._zi.copy())
        return x

    def rows(self, k0: int, k1: int) -> np.ndarray:
        if k0 != self._pos:
            self._seek_to(k0)
        out = [self._draw(min(k1 - self._pos, TRUTH_WINDOW - self._pos % TRUTH_WINDOW))
               for _ in iter(lambda: self._pos < k1, False)]
        return out[0] if len(out) == 1 else np.concatenate(out) if out else np.zeros((0, 6))


def column_std(draws: Draws, steps: int) -> np.ndarray:
    """``x.std(axis=0)`` of the whole ``(steps, 6)`` draw, to the last bit, from two passes of windows.

    NumPy's ``std`` along axis 0 of a C-ordered array: the mean is a row-by-row sum (each column's
    running sum plus the next row, in order: no pairwise tree along axis 0) divided by ``n``, then the
    same sum of the squared deviations, divided by ``n``, and its square root. Each pass continues the
    running sum across windows by stacking it on top of the next window (the same additions in the
    same order)."""

    def total(square_from: np.ndarray | None) -> np.ndarray:
        acc: np.ndarray | None = None
        for k0 in range(0, steps, TRUTH_WINDOW):
            x = draws.rows(k0, min(steps, k0 + TRUTH_WINDOW))
            if square_from is not None:
                x = x - square_from
                x = np.multiply(x, x, out=x)
            acc = np.add.reduce(x if acc is None else np.vstack((acc[None], x)), axis=0)
        assert acc is not None
        return acc

    mean = total(None) / steps
    return np.sqrt(total(mean) / steps)  # type: ignore[no-any-return]


class _Source:
    """One disturbance source's rows: pointwise in t, or (``random``) filtered draws over the run's std."""

    def __init__(self, cfg: DisturbanceSource, rate: float, steps: int, rng: np.random.Generator) -> None:
        self.cfg, self.rate = cfg, rate
        self.draws: Draws | None = None
        if cfg.kind == "random":
            ba = butter2(min(cfg.bandwidth / (0.5 * rate), 0.99))
            self.draws = Draws(rng, steps, (np.asarray(ba[0]), np.asarray(ba[1])))
            std = column_std(self.draws, steps)
            std[std == 0] = 1.0
            self.std = std
            self.amp = np.array(cfg.wrench, dtype=float)

    def rows(self, k0: int, k1: int) -> np.ndarray:
        if self.draws is None:
            return _deterministic(self.cfg, self.rate, k0, k1)
        cfg = self.cfg
        t = np.arange(k0, k1) / self.rate
        active = t >= cfg.start - 1e-12
        if cfg.duration is not None:
            active &= t < cfg.start + cfg.duration - 1e-12
        return active[:, None] * (self.draws.rows(k0, k1) / self.std) * self.amp[None, :]  # type: ignore[no-any-return]


@dataclass(frozen=True)
class TruthWindow:
    """Rows ``[k0, k0 + n)`` of the truth profiles a plant reads per step."""

    k0: int
    d: np.ndarray  # (n, 6) the EE wrench
    wrench_on: np.ndarray  # (n,) whether d is not zero
    attached: np.ndarray  # (n,) whether the payload is on
    noise: np.ndarray  # (n, 6) the velocity noise


class Truth:
    """A run's truth profiles (:func:`disturbance_profile`, :func:`attached_steps`, the velocity noise of
    :func:`sensing`, :func:`true_parameters`) by window, bit-identical to the whole arrays those give.

    ``random`` disturbances are normalized by the whole run's sample std: computed here, exactly, by
    two passes over the regenerated draws (:func:`column_std`). Windows of :data:`TRUTH_WINDOW` steps
    aligned to step 0; the last two are kept.
    """

    def __init__(self, cfg: RunConfig, steps: int | None = None) -> None:
        self.cfg = cfg
        self.steps = cfg.steps() if steps is None else steps
        self.rate = cfg.rate
        rng_d, rng_s = random_streams(cfg.seed)
        dist = cfg.disturbance
        self._sources = [_Source(dist, self.rate, self.steps, rng_d)]
        if dist.sources:
            seeds = rng_d.bit_generator.seed_seq.spawn(len(dist.sources))  # type: ignore[attr-defined]
            self._sources += [_Source(src, self.rate, self.steps, np.random.default_rng(seed))
                              for src, seed in zip(dist.sources, seeds, strict=True)]
        self.noise_std = float(cfg.sensing.velocity_noise)
        self._noise = Draws(rng_s, self.steps) if self.noise_std > 0 else None
        self._windows: dict[int, TruthWindow] = {}
        self._payload: np.ndarray | None = None

    def d_rows(self, k0: int, k1: int) -> np.ndarray:
        """Rows of :func:`disturbance_profile`: ``kind``'s, plus each source's, added in that order."""
        d = self._sources[0].rows(k0, k1)
        for src in self._sources[1:]:
            d = d + src.rows(k0, k1)
        return d

    def noise_rows(self, k0: int, k1: int) -> np.ndarray:
        if self._noise is None:
            return np.zeros((max(0, k1 - k0), 6))
        return self._noise.rows(k0, k1) * self.noise_std  # type: ignore[no-any-return]

    def attached_rows(self, k0: int, k1: int) -> np.ndarray:
        """Rows of :func:`attached_steps` (pointwise in t)."""
        cfg = self.cfg
        t = np.arange(k0, k1) * cfg.dt
        p = cfg.plant.payload
        on = np.ones(k1 - k0, dtype=bool) if p.pick_time is None else t >= p.pick_time - 1e-12
        if p.place_time is not None:
            on &= t < p.place_time - 1e-12
        return on & (float(p.mass or 0.0) > 0)

    def any_attached(self) -> bool:
        """Whether the payload is on at any step of the run (without the whole profile)."""
        return any(bool(self.attached_rows(k0, min(self.steps, k0 + TRUTH_WINDOW)).any())
                   for k0 in range(0, self.steps, TRUTH_WINDOW))

    def theta_rows(self, robot: Robot, names: tuple[str, ...], k0: int, k1: int) -> np.ndarray:
        """Rows of :func:`true_parameters`."""
        k0, k1 = max(0, k0), min(k1, self.steps)
        theta = np.zeros((max(0, k1 - k0), len(names)))
        col = 0
        if any(n.startswith("payload.") for n in names):
            if self._payload is None:
                self._payload = payload_parameters(robot.model, robot.ee_frame_id, payload_of(self.cfg))
            theta[:, :10] = self.attached_rows(k0, k1)[:, None] * self._payload[None, :]
            col = 10
        if any(n.startswith("fv.") for n in names):
            theta[:, col : col + 6] = self.cfg.plant.viscous
            theta[:, col + 6 : col + 12] = self.cfg.plant.coulomb
        return theta

    def d_window_rows(self, k0: int, k1: int) -> np.ndarray:
        """Rows ``[k0, k1)`` of the wrench cut from the windows (the random draws stay in order)."""
        return self.window_rows("d", k0, k1)

    def window_rows(self, name: str, k0: int, k1: int) -> np.ndarray:
        """Rows ``[k0, k1)`` of the :class:`TruthWindow` field ``name`` (``d``, ``noise``) cut from the windows:
        the last two are held, so rows near the step a run is at cost no draw."""
        parts = []
        for w in range(k0 // TRUTH_WINDOW, max(k0, k1 - 1) // TRUTH_WINDOW + 1):
            win = self.window_at(w * TRUTH_WINDOW)
            rows = getattr(win, name)
            parts.append(rows[max(k0, win.k0) - win.k0 : min(k1, win.k0 + rows.shape[0]) - win.k0])
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def window_at(self, k: int) -> TruthWindow:
        """The window holding step ``k`` (clamped to the run)."""
        w = min(max(int(k), 0), self.steps - 1) // TRUTH_WINDOW
        got = self._windows.get(w)
        if got is None:
            k0, k1 = w * TRUTH_WINDOW, min(self.steps, (w + 1) * TRUTH_WINDOW)
            d = self.d_rows(k0, k1)
            got = TruthWindow(k0, d, np.any(d, axis=1), self.attached_rows(k0, k1), self.noise_rows(k0, k1))
            self._windows[w] = got
            while len(self._windows) > 2:
                self._windows.pop(next(iter(self._windows)))
        return got


def streamed_sensing(cfg: SensingConfig, truth: Truth, dt: float = 1e-3) -> Sensing:
    """:func:`sensing` with the noise drawn window by window from ``truth`` (the same bits)."""
    alpha = 1.0 - float(np.exp(-2 * np.pi * cfg.velocity_cutoff * dt)) if cfg.velocity_cutoff > 0 else None
    return Sensing(cfg.encoder_resolution, None, alpha, dt, truth=truth)


class TruthRows:
    """What a plant reads of its :class:`Truth` per step, a window at a time.

    The hot path is ``i = k − _w0``, one range test, then rows ``_d[i]``, ``_wrench_on[i]``,
    ``_attached[i]``; :meth:`hold_window` moves to the window holding ``k`` (forward in a run, back to
    the start when a host simulator restarts). ``d``, ``wrench_on`` and ``attached`` are the whole
    profiles, materialized on first access (for tests and analysis; a run never needs them).
    """

    truth: Truth
    _w0 = 0
    _wn = 0
    _d: np.ndarray
    _wrench_on: np.ndarray
    _attached: np.ndarray

    def hold_window(self, k: int) -> int:
        """Hold the truth window with step ``k``; ``k``'s row in it."""
        w = self.truth.window_at(k)
        self._w0, self._wn = w.k0, w.d.shape[0]
        self._d, self._wrench_on, self._attached = w.d, w.wrench_on, w.attached
        return k - w.k0

    def _whole(self, name: str) -> np.ndarray:
        cache = self.__dict__.setdefault("_whole_truth", {})
        if name not in cache:
            steps = self.truth.steps
            if name == "attached":
                cache[name] = self.truth.attached_rows(0, steps)
            elif name == "d":
                cache[name] = self.truth.d_rows(0, steps)
            else:
                cache[name] = np.any(self._whole("d"), axis=1)
        return cache[name]  # type: ignore[no-any-return]

    @property
    def d(self) -> np.ndarray:
        """(steps, 6) the EE wrench of every step (N, N·m, world frame), held whole on first access."""
        return self._whole("d")

    @property
    def wrench_on(self) -> np.ndarray:
        """(steps,) the steps whose ``Jᵀ d`` term is not zero."""
        return self._whole("wrench_on")

    @property
    def attached(self) -> np.ndarray:
        """(steps,) whether the payload is on at each step."""
        return self._whole("attached")
