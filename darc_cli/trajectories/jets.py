"""Vector jets (a signal and its first two time derivatives) and the scalar time-laws built from them.

Every generator writes its path as jets composed with a C³ time-law, so that the path starts
and ends at rest and is C² everywhere (the conventions of docs/design.md §2 and §5).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "Jet",
    "compose",
    "ramp_integral",
    "ramped_phase",
    "smoothstep",
    "zero_jet",
]


class Jet(NamedTuple):
    """A vector signal and its first two derivatives, stacked over samples."""

    x: np.ndarray
    d1: np.ndarray
    d2: np.ndarray


def smoothstep(u: np.ndarray) -> Jet:
    """Quintic 10u³ − 15u⁴ + 6u⁵ on [0, 1] (held outside) and its u-derivatives.

    Zero first and second derivatives at both ends: the minimum-jerk profile.
    """
    u = np.clip(u, 0.0, 1.0)
    return Jet(
        u**3 * (10.0 + u * (-15.0 + 6.0 * u)),
        30.0 * u**2 * (1.0 - u) ** 2,
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )


def ramp_integral(tau: np.ndarray, half: float) -> Jet:
    """``I(τ) = ∫ H``, H the quintic smoothstep from 0 at τ = −half to 1 at +half.

    ``I = 0`` before the blend and ``I = τ`` after it (by symmetry of H the
    blend loses exactly half a blend-width). ``İ = H ∈ C²`` so ``I ∈ C³``:
    differences of such ramps are the building block of the C² time-laws below.
    """
    u = np.clip((tau + half) / (2.0 * half), 0.0, 1.0)
    inside = 2.0 * half * u**4 * (2.5 + u * (-3.0 + u))  # 2h ∫₀ᵘ smoothstep
    step = smoothstep(u)
    return Jet(np.where(tau >= half, tau, inside), step.x, step.d1 / (2.0 * half))


def ramped_phase(t: np.ndarray, ramp: float, duration: float) -> Jet:
    """Warped time s(t): ṡ rises 0 → 1 over [0, ramp], falls 1 → 0 over the last ramp.

    ``s = I(t − ramp/2) − I(t − duration + ramp/2)`` goes from 0 to
    ``duration − ramp`` with ``ṡ = s̈ = 0`` at both ends: C³, so any smooth
    curve ``f(s(t))`` starts and ends at rest with no step in acceleration.
    """
    half = ramp / 2.0
    rise, fall = ramp_integral(t - half, half), ramp_integral(t - duration + half, half)
    return Jet(*(r - f for r, f in zip(rise, fall, strict=True)))


def compose(f: Jet, s: Jet) -> Jet:
    """Chain rule: a curve f(s) with s-derivatives, evaluated along s(t)."""
    ds, dds = s.d1[:, None], s.d2[:, None]
    return Jet(f.x, f.d1 * ds, f.d2 * ds**2 + f.d1 * dds)


def zero_jet(n: int) -> Jet:
    """Zero vector signal of n samples."""
    z = np.zeros((n, 3))
    return Jet(z, z, z)
