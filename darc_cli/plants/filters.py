"""The band-limited disturbance's filter: SciPy's 2nd-order Butterworth and ``lfilter``, without ``scipy.signal``.

Importing ``scipy.signal`` costs ≈ 1.5 s of CPU, more than a 10 s run of the paper's
``payload+disturbance`` scenario simulates in, for two small functions. :func:`butter2` is
``scipy.signal.butter(2, wn)``'s own computation (prototype poles, pre-warp, bilinear transform,
polynomial expansion) in the same NumPy operations, so the same bits; :func:`lfilter` is the compiled
direct form II transposed in SciPy's operation order (``darc_cli._native.lfilter``), or SciPy's own
where the extension is not there. Tests hold both to SciPy bit for bit.
"""

from __future__ import annotations

import numpy as np

from darc_cli import native

__all__ = ["butter2", "lfilter"]


def _poly(zeros: np.ndarray) -> np.ndarray:
    """The monic polynomial of ``zeros`` (SciPy's ``_polyutils.poly``: NumPy's ``poly`` by convolution)."""
    a = np.ones((1,), dtype=zeros.dtype)
    one = np.ones_like(zeros[0])
    for zero in zeros:
        a = np.convolve(a, np.stack((one, -zero)), mode="full")
    if np.iscomplexobj(a):  # conjugate roots: the coefficients are real
        roots = np.asarray(zeros, dtype=np.complex128)
        if np.all(np.sort(np.imag(roots)) == np.sort(np.imag(np.conj(roots)))):
            a = np.real(a).copy()
    return a


def butter2(wn: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of the digital 2nd-order Butterworth low-pass with cutoff ``wn`` (0 < wn < 1, × Nyquist)."""
    if not 0.0 < wn < 1.0:
        raise ValueError(f"the cutoff must be within (0, 1) of the Nyquist frequency, not {wn}")
    m = np.arange(-1, 2, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / 4)  # the analog prototype's poles (buttap), gain 1, no zeros
    fs = 2.0
    wo = float(2 * fs * np.tan(np.pi * np.asarray(wn, dtype=np.float64) / fs))  # pre-warped cutoff
    p, k = wo * p, 1.0 * wo**2  # lp2lp_zpk: relative degree 2
    fs2 = 2.0 * fs  # bilinear_zpk: both zeros at infinity go to −1
    p_z = (fs2 + p) / (fs2 - p)
    k_z = k * np.real(np.prod(np.zeros(0)) / np.prod(fs2 - p))
    b = np.multiply(np.asarray(k_z, dtype=np.float64).reshape(1), _poly(-np.ones(2)))
    return b, _poly(p_z)


def lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.lfilter(b, a, x, axis=0, zi=zi)``: the filtered rows of ``x`` (n, m) and the final state."""
    ext = native.module()
    if ext is None:
        from scipy import signal

        return signal.lfilter(b, a, x, axis=0, zi=zi)  # type: ignore[no-any-return]
    y = np.empty(x.shape)
    z = np.array(zi, dtype=np.float64, order="C")
    ext.lfilter(np.ascontiguousarray(b, dtype=np.float64), np.ascontiguousarray(a, dtype=np.float64),
                np.ascontiguousarray(x, dtype=np.float64), z, y)
    return y, z
