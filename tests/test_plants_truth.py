"""The shared sensor model (darc_cli.plants.truth.Sensing): its compiled ``measure`` against the NumPy reference.

The compiled call does the NumPy lines' IEEE operations in the same order, so every reading is the same
bits, across noise windows, with the velocity filter, after a reset and when a step is asked twice.
Skipped where the extension is not built or ``DARC_NATIVE=0``.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from darc_cli import native
from darc_cli.config import RunConfig, resolve_config
from darc_cli.plants.truth import TRUTH_WINDOW, Sensing, Truth, sensing, streamed_sensing

needs_native = pytest.mark.skipif(not native.available(), reason=native.status())


def _states(n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = np.cumsum(rng.normal(0.0, 1e-3, (n, 6)), axis=0) + rng.uniform(-2, 2, 6)
    v = rng.normal(0.0, 0.5, (n, 6))
    if n > 7:
        q[5] = -0.5e-5  # about a tie of the quantizer: round half to even, as NumPy's round
        v[7] = -0.0  # −0 + 0 noise is +0 in both
    return q, v


def _pair(make: object) -> tuple[Sensing, Sensing]:
    with native.python_only():
        reference = make()  # type: ignore[operator]
    compiled = make()  # type: ignore[operator]
    assert not reference.compiled and compiled.compiled
    return reference, compiled


def _assert_same_readings(reference: Sensing, compiled: Sensing, q: np.ndarray, v: np.ndarray,
                          steps: range) -> None:
    for k in steps:
        a, b = reference.measure(k, q[k], v[k]), compiled.measure(k, q[k], v[k])
        assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes(), k


@needs_native
@pytest.mark.parametrize("cutoff", [0.0, 40.0])
def test_compiled_sensing_gives_the_numpy_readings_bit_for_bit(cutoff: float) -> None:
    """Quantized encoder, noisy (and, with a cut-off, filtered) velocity: the same bits at every step."""
    sense = RunConfig().sensing.model_copy(update={"encoder_resolution": 1e-5, "velocity_noise": 1e-3,
                                                   "velocity_cutoff": cutoff})
    n = 600
    reference, compiled = _pair(lambda: sensing(sense, n, np.random.default_rng(7)))
    q, v = _states(n)
    _assert_same_readings(reference, compiled, q, v, range(n))
    reference.reset()
    compiled.reset()
    _assert_same_readings(reference, compiled, q, v, range(0, n, 3))  # after a reset: the filter at rest again


@needs_native
def test_compiled_sensing_reads_the_same_across_noise_windows() -> None:
    """A streamed run's noise, fetched window by window from its Truth: the same bits over a window's edge."""
    cfg, _ = resolve_config(None, {"robot": "ur5", "scenario": "payload+disturbance",
                                   "duration": (TRUTH_WINDOW + 50) / 1000})
    reference, compiled = _pair(lambda: streamed_sensing(cfg.sensing, Truth(cfg), cfg.dt))
    q, v = _states(cfg.steps())
    _assert_same_readings(reference, compiled, q, v, range(TRUTH_WINDOW - 20, TRUTH_WINDOW + 20))
    _assert_same_readings(reference, compiled, q, v, range(0, 5))  # back to the first window (a restart)


@needs_native
def test_compiled_filter_gives_one_reading_per_step_and_no_quantizer_at_zero_resolution() -> None:
    """Asked twice for one step, the filtered estimate is the same reading; resolution 0 passes q through."""
    reference, compiled = _pair(lambda: Sensing(0.0, np.zeros((10, 6)), 0.3, 1e-3))
    q, v = _states(10)
    for k in range(10):
        first = compiled.measure(k, q[k], v[k])
        again = compiled.measure(k, q[k] + 1.0, v[k] + 1.0)
        ref = reference.measure(k, q[k], v[k])
        assert np.array_equal(first[0], q[k]) and np.array_equal(first[1], again[1]) and np.array_equal(
            first[1], ref[1])


@needs_native
def test_compiled_sensing_returns_fresh_arrays() -> None:
    """Each reading is a fresh array: a later step never changes what an earlier one returned."""
    compiled = Sensing(1e-3, np.zeros((3, 6)), None, 1e-3)
    q, v = _states(3)
    first = compiled.measure(0, q[0], v[0])
    kept = (first[0].copy(), first[1].copy())
    compiled.measure(1, q[1], v[1])
    assert np.array_equal(first[0], kept[0]) and np.array_equal(first[1], kept[1])


@needs_native
def test_compiled_sensing_refuses_a_step_past_the_held_noise() -> None:
    """A held noise array of n rows: step n is an error, as in the NumPy reference."""
    compiled = Sensing(1e-3, np.zeros((3, 6)), None, 1e-3)
    with pytest.raises(AssertionError, match="past the held velocity noise"):
        compiled.measure(3, np.zeros(6), np.zeros(6))


@pytest.mark.parametrize("python_only", [False, True])
def test_readings_in_bulk_are_the_per_step_readings(python_only: bool) -> None:
    """Sensing.readings of a block of true rows gives what measure gave at each step, bit for bit, across
    a noise window's edge; the filtered estimate (stateful) has none."""
    cfg, _ = resolve_config(None, {"robot": "ur5", "scenario": "payload+disturbance",
                                   "duration": (TRUTH_WINDOW + 50) / 1000})
    with native.python_only() if python_only else contextlib.nullcontext():
        sense = streamed_sensing(cfg.sensing, Truth(cfg), cfg.dt)
        filtered = Sensing(1e-5, np.zeros((4, 6)), 0.3, 1e-3)
    q, v = _states(cfg.steps())
    k0, k1 = TRUTH_WINDOW - 30, TRUTH_WINDOW + 30
    steps = [sense.measure(k, q[k], v[k]) for k in range(k0, k1)]
    got = sense.readings(k0, q[k0:k1], v[k0:k1])
    assert got is not None
    assert got[0].tobytes() == np.array([s[0] for s in steps]).tobytes()
    assert got[1].tobytes() == np.array([s[1] for s in steps]).tobytes()
    assert filtered.readings(0, q[:4], v[:4]) is None


def test_readings_past_held_noise_are_refused() -> None:
    """A held noise array of n rows has no readings past row n."""
    sense = Sensing(1e-3, np.zeros((3, 6)), None, 1e-3)
    with pytest.raises(IndexError, match="past the held velocity noise"):
        sense.readings(2, np.zeros((2, 6)), np.zeros((2, 6)))
