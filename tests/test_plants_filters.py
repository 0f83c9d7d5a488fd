"""The disturbance filter without scipy.signal: SciPy's Butterworth design and lfilter, bit for bit."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from darc_cli import native
from darc_cli.plants.filters import butter2, lfilter


def test_butter2_is_scipys_butterworth_bit_for_bit():
    """butter2(wn) gives the very doubles of scipy.signal.butter(2, wn) over the whole range of cutoffs."""
    rng = np.random.default_rng(0)
    for wn in [*rng.uniform(1e-4, 0.99, 500), 2 / 500, 0.004, 0.5, 0.99]:
        b, a = butter2(float(wn))
        B, A = signal.butter(2, wn)
        assert b.tobytes() == np.asarray(B, dtype=float).tobytes() and a.tobytes() == np.asarray(A).tobytes(), wn


@pytest.mark.parametrize("wn", [0.0, 1.0, -0.2, 1.5])
def test_butter2_refuses_a_cutoff_outside_nyquist(wn):
    """A cutoff outside (0, 1) of the Nyquist frequency is refused, as SciPy refuses it."""
    with pytest.raises(ValueError, match="cutoff"):
        butter2(wn)


@pytest.mark.parametrize("compiled", [True, False])
def test_lfilter_is_scipys_bit_for_bit_with_its_state_carried(compiled):
    """lfilter over rows in windows, its state carried, gives SciPy's output and final state bit for bit, the
    compiled filter and the SciPy fallback alike (also for a filter whose a[0] is not 1)."""
    if compiled and not native.available():
        pytest.skip("the compiled extension is not built")
    rng = np.random.default_rng(1)
    x = rng.standard_normal((5000, 6))
    for b, a in (butter2(0.004), butter2(0.7), (np.array([0.3, -0.1, 0.05]), np.array([1.7, 0.2, -0.3]))):
        want, want_z = signal.lfilter(b, a, x, axis=0, zi=np.zeros((2, 6)))
        z = np.zeros((2, 6))
        parts = []
        with contextlib.nullcontext() if compiled else native.python_only():
            for k in range(0, 5000, 1337):
                y, z = lfilter(b, a, x[k : k + 1337], z)
                parts.append(y)
        assert np.concatenate(parts).tobytes() == want.tobytes() and z.tobytes() == want_z.tobytes()


@pytest.mark.process
def test_a_disturbed_run_does_not_import_scipy_signal(tmp_path):
    """A run of the paper's payload+disturbance scenario filters its band-limited wrench without importing
    scipy.signal (≈ 1.5 s of CPU), where the compiled extension is there."""
    if not native.available():
        pytest.skip("the compiled extension is not built")
    code = ("import sys\nfrom darc_cli.simulation import simulate\n"
            "r = simulate({'robot': 'ur5', 'scenario': 'payload+disturbance', 'duration': 0.3})\n"
            "print(r.metrics.position_rms_mm > 0, 'scipy.signal' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env={**os.environ, "DARC_CACHE_DIR": str(tmp_path)})
    assert done.stdout.split() == ["True", "False"], done.stdout + done.stderr
