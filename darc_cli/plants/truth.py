"""What every plant engine shares: the true payload and θ_true, the EE wrench profile, the sensors
and the actuator chain (DESIGN.md §4, §9). Engine-independent, so two engines given one config see
the same disturbance draw, the same noise and the same actuators.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from darc_cli.config import DisturbanceConfig, DisturbanceSource, RunConfig, SensingConfig
from darc_cli.robot import Robot
from darc_cli.taskspace import Payload, payload_parameters

__all__ = [
    "Actuators",
    "Sensing",
    "attached_steps",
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
    t = np.arange(steps) / rate
    amp = np.array(cfg.wrench, dtype=float)
    active = t >= cfg.start - 1e-12
    if cfg.duration is not None:
        active &= t < cfg.start + cfg.duration - 1e-12
    if cfg.kind == "none":
        return np.zeros((steps, 6))
    if cfg.kind == "constant":
        return np.tile(amp, (steps, 1))
    if cfg.kind == "step":
        return active[:, None] * amp[None, :]
    if cfg.kind == "impulse":
        width = cfg.duration if cfg.duration is not None else 1.0 / rate
        pulse = (t >= cfg.start - 1e-12) & (t < cfg.start + max(width, 1.0 / rate) - 1e-12)
        return pulse[:, None] * amp[None, :]
    if cfg.kind == "sine":
        phase = 2 * np.pi * cfg.frequency * (t - cfg.start)
        return (active * np.sin(phase))[:, None] * amp[None, :]
    # random: white noise through a 2nd-order Butterworth, rescaled to unit variance
    # so `wrench` is the standard deviation per axis whatever the bandwidth.
    from scipy import signal  # here, not at the top: it costs ≈ 75 MB and 0.5 s, for this one kind

    white = rng.standard_normal((steps, 6))
    nyquist = 0.5 * rate
    b, a = signal.butter(2, min(cfg.bandwidth / nyquist, 0.99))
    colored = signal.lfilter(b, a, white, axis=0)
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


@dataclass
class Sensing:
    """Encoder quantization and the velocity measurement, noise drawn up front from the run's seed.

    Velocity: the true q̇ plus white noise, or with ``alpha`` set (``sensing.velocity_cutoff > 0``) the
    finite difference of the quantized encoder through a first-order low-pass,
    ``y_k = y_{k−1} + α ((q_m,k − q_m,k−1)/dt − y_{k−1})``, ``α = 1 − exp(−2π f_c dt)`` (the exact
    discretization of ``1/(1 + s/(2π f_c))``), plus the same noise. Its state starts at rest
    (``y = v(0)``, previous reading the first one) and ``reset`` restores that.
    """

    resolution: float
    velocity_noise: np.ndarray  # (N, 6)
    alpha: float | None = None
    dt: float = 1e-3
    _prev: np.ndarray | None = field(default=None, repr=False)
    _y: np.ndarray | None = field(default=None, repr=False)
    _last: tuple[int, np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def quantize(self, q: np.ndarray) -> np.ndarray:
        return np.round(q / self.resolution) * self.resolution if self.resolution > 0 else q

    def measure(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q_m = self.quantize(q)
        if self.alpha is None:
            return q_m, v + self.velocity_noise[k]
        if self._last is not None and self._last[0] == k:  # asked twice for one step: same reading
            return self._last[1], self._last[2]
        if self._prev is None or self._y is None:
            self._prev, self._y = q_m, np.array(v, dtype=float)
        raw = (q_m - self._prev) / self.dt
        self._y = self._y + self.alpha * (raw - self._y)
        self._prev = q_m
        out = (q_m, self._y + self.velocity_noise[k])
        self._last = (k, *out)
        return out

    def reset(self) -> None:
        self._prev = self._y = self._last = None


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
