"""MetricsAccumulator: window by window, the bits of compute_metrics on the whole trace."""

from __future__ import annotations

import math
import os
import tracemalloc
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from darc_cli import metrics_online
from darc_cli.config import shipped_scenarios
from darc_cli.loop import Trace
from darc_cli.metrics import compute_metrics
from darc_cli.metrics_online import MetricsAccumulator, ScratchTable, pairwise_sum
from darc_cli.reference import DesiredTrajectory
from darc_cli.robot import Robot
from darc_cli.simulation import SimulationResult
from darc_cli.window import InputWindow, desired_rows
from tests.sims import run

GAMMA0 = [0.0] * 22
SCENARIOS: dict[str, dict[str, Any]] = {
    "payload": {"scenario": "payload", "duration": 1.0},
    "disturbance-noisy": {"scenario": "disturbance", "duration": 1.0},
    "identification": {"scenario": "identification", "duration": 2.0},
    "identification-noisy": {"scenario": "identification-noisy", "duration": 1.5},
    "pick-place": {"scenario": "payload-change", "duration": 2.5},
    "unmodelled": {"scenario": "unmodelled", "duration": 1.0},
    "stop-threshold": {"scenario": "payload", "duration": 2.0, "stop": {"max_position_error": 0.0008}},
    "blow-up": {"scenario": "payload", "duration": 1.0, "plant": {"saturation": False},
                "controller": {"kind": "pd", "K": [1e9] * 6}},
    "pd": {"scenario": "payload", "duration": 1.0, "controller": {"kind": "pd"}},
    "saturating": {"scenario": "unmodelled", "duration": 1.0, "plant": {"initial_offset": [0.02, 0, 0, 0, 0, 0]}},
    "computed-torque": {"scenario": "nominal", "duration": 1.0, "controller": {"kind": "computed-torque"}},
    "nonlinear-gamma0": {"scenario": "payload", "duration": 1.0,
                         "controller": {"kind": "nonlinear", "gamma": GAMMA0}},
    "mujoco-noisy": {"scenario": "payload+disturbance", "duration": 1.0, "plant": {"engine": "mujoco"}},
    # the rest of the shipped scenarios, short
    **{name: {"scenario": name, "duration": 1.0}
       for name in ("nominal", "convergence", "identification-not-in-span", "payload+disturbance")},
}


def same(a: Any, b: Any) -> bool:
    """Equal to the bit: NaN equals NaN, 0.0 differs from -0.0, types must match."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return type(b) is float and ((math.isnan(a) and math.isnan(b)) or
                                     (a == b and math.copysign(1.0, a) == math.copysign(1.0, b)))
    return type(a) is type(b) and a == b


def trace_window(trace: Trace, k0: int, k1: int, spare: int = 0) -> Trace:
    """Rows ``[k0, k1)`` of a whole trace as the loop's window (``spare`` unfilled rows after them)."""
    def rows(x: np.ndarray) -> np.ndarray:
        out = np.zeros((k1 - k0 + spare, *x.shape[1:]), dtype=x.dtype)
        out[: k1 - k0] = x[k0:k1]
        return out
    arrays = {f.name: rows(getattr(trace, f.name)) for f in fields(trace)
              if isinstance(getattr(trace, f.name), np.ndarray) and f.name not in ("theta_min", "theta_max", "control")}
    return Trace(**arrays, parameter_names=trace.parameter_names, theta_min=trace.theta_min,
                 theta_max=trace.theta_max, steps_done=k1 - k0, k0=k0)


def input_window(trace: Trace, desired: DesiredTrajectory, k0: int, k1: int) -> InputWindow:
    return InputWindow(k0, desired_rows(desired, k0, k1), trace.theta_true[k0:k1], trace.d[k0:k1])


def accumulator(result: SimulationResult, trace: Trace, **kw: Any) -> MetricsAccumulator:
    cfg = result.config
    ideal = np.array_equal(trace.q, trace.q_meas, equal_nan=True) and np.array_equal(trace.v, trace.v_meas,
                                                                                     equal_nan=True)
    return MetricsAccumulator(result.robot, trace.parameter_names, trace.theta_min, trace.theta_max, rate=cfg.rate,
                              steps=cfg.steps(), ideal_sensing=ideal, **kw)


def feed(acc: MetricsAccumulator, trace: Trace, desired: DesiredTrajectory, stop: int, sizes: list[int],
         rng: np.random.Generator) -> None:
    """Windows of the given sizes (cycled) up to step ``stop``; some with spare rows, some handed twice."""
    k, i = 0, 0
    while k < stop:
        k1 = min(stop, k + sizes[i % len(sizes)])
        spare = int(rng.integers(0, 3))
        if rng.random() < 0.3 and k1 - k > 1:  # handed first half filled, then whole (the loop's repeated call)
            half = (k1 - k) // 2
            acc.add(trace_window(trace, k, k + half, spare + k1 - k - half), input_window(trace, desired, k, k1),
                    half)
        acc.add(trace_window(trace, k, k1, spare), input_window(trace, desired, k, k1), k1 - k)
        k, i = k1, i + 1


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_random_windows_and_stops_give_compute_metrics_bits(name: str) -> None:
    """For each scenario, random window partitions and random stop steps give compute_metrics' bits."""
    result = run(**SCENARIOS[name])
    trace, desired = result.trace, result.desired
    n = trace.steps_done
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    partitions = [[n], [1], [int(x) for x in rng.integers(1, 400, 7) | 1], [1000], [1, 2, 3, 997]]
    stops = [n, 1, 2, *(int(x) for x in rng.integers(1, n + 1, 2))]
    for stop in stops:
        reference = compute_metrics(result.robot, replace(trace, steps_done=stop), desired).to_dict()
        for sizes in (partitions if stop == n else partitions[2:4]):
            with accumulator(result, trace) as acc:
                feed(acc, trace, desired, stop, sizes, rng)
                got = acc.result().to_dict()
            wrong = [key for key in reference if not same(got[key], reference[key])]
            assert not wrong, f"{name}, stop {stop}, windows {sizes[:4]}: {wrong}"


def test_scenarios_cover_every_path() -> None:
    """The scenarios above cover ideal and measured sensing, adaptation, Γ = 0, no θ̂, saturation, early stops
    and a state that blew up."""
    results = {name: run(**cfg) for name, cfg in SCENARIOS.items()}
    assert not np.array_equal(results["disturbance-noisy"].trace.v, results["disturbance-noisy"].trace.v_meas)
    assert not np.array_equal(results["unmodelled"].trace.q, results["unmodelled"].trace.q_meas)
    assert results["identification"].metrics.parameter_settle_10pct_s
    assert not results["nonlinear-gamma0"].metrics.parameter_settle_10pct_s
    assert results["pd"].trace.parameter_names == ()
    assert 0 < results["saturating"].metrics.saturation_fraction < 1
    assert results["stop-threshold"].trace.stop_reason.startswith("diverged: position")
    assert not np.isfinite(results["blow-up"].trace.q).all()
    assert results["pick-place"].trace.theta_true[0, 0] != results["pick-place"].trace.theta_true[-1, 0]
    assert {cfg["scenario"] for cfg in SCENARIOS.values()} == set(shipped_scenarios())


def synthetic_trace(n: int, p: int, rng: np.random.Generator, adapting: bool = True) -> Trace:
    """A trace with ideal sensing (so compute_metrics needs no robot FK), ``p`` adapted parameters."""
    tr = Trace.allocate(n, p)
    tr.t[:] = np.arange(n) * 1e-3
    tr.q[:] = rng.normal(size=(n, 6))
    tr.q_meas[:] = tr.q
    tr.v[:] = rng.normal(size=(n, 6))
    tr.v_meas[:] = tr.v
    tr.e[:] = rng.normal(size=(n, 6)) * 10.0 ** rng.integers(-9, -1, (n, 1))
    tr.tau[:] = rng.normal(size=(n, 6)) * 50
    tr.saturated[:] = rng.random(n) < 0.1
    tr.theta_true[:] = rng.normal(size=p)
    drift = np.exp(-np.arange(n) / (0.3 * n))[:, None] * rng.normal(size=(1, p)) if adapting else 0.0
    tr.theta_hat[:] = tr.theta_true + drift
    if adapting:
        tr.theta_hat[n // 3: n // 2, 0] = 5.0  # on the upper bound for a while
    tr.parameter_names = tuple(f"p{i}" for i in range(p))
    tr.theta_min, tr.theta_max = np.full(p, -5.0), np.full(p, 5.0)
    tr.steps_done = n
    return tr


def synthetic_desired() -> DesiredTrajectory:
    """An empty-bodied reference: with ideal sensing the accumulator reads none of its rows."""
    return desired_rows(run(**SCENARIOS["payload"]).desired, 0, 0)


def ur5() -> Robot:
    """The robot of the cached payload run (synthetic traces with ideal sensing never need its FK)."""
    return run(**SCENARIOS["payload"]).robot


@pytest.mark.parametrize("p", [1, 2, 7])
def test_synthetic_long_runs_with_small_leaves(p: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Long synthetic runs (p = 1: NumPy's pairwise column; p ≥ 2: row by row), read back by many leaves."""
    monkeypatch.setattr(metrics_online, "LEAF_BYTES", 8 * 200)
    rng = np.random.default_rng(p)
    n = 30011
    tr = synthetic_trace(n, p, rng)
    empty = synthetic_desired()
    for stop in (n, 20000, 7777, 129, 1):
        reference = compute_metrics(ur5(), replace(tr, steps_done=stop), empty).to_dict()
        acc = MetricsAccumulator(ur5(), tr.parameter_names, tr.theta_min, tr.theta_max,
                                 rate=1000.0, steps=n, ideal_sensing=True)
        with acc:
            k = 0
            for size in rng.integers(1, 3000, 100):
                k1 = min(stop, k + int(size))
                if k1 > k:
                    window = InputWindow(k, empty, tr.theta_true[k:k1], tr.d[k:k1])
                    acc.add(trace_window(tr, k, k1), window, k1 - k)
                k = k1
            if k < stop:
                acc.add(trace_window(tr, k, stop), InputWindow(k, empty, tr.theta_true[k:stop], tr.d[k:stop]),
                        stop - k)
            got = acc.result().to_dict()
        assert [key for key in reference if not same(got[key], reference[key])] == [], f"stop {stop}"


def _numpy_pairwise(a: np.ndarray) -> float:
    """NumPy's pairwise summation (loops_utils.h: 8 lanes up to 128, split at n/2 rounded down to 8), in Python."""
    n = len(a)
    if n < 8:
        res = 0.0
        for x in a:
            res += x
        return res
    if n <= 128:
        r = [float(x) for x in a[:8]]
        i = 8
        while i < n - n % 8:
            for j in range(8):
                r[j] += a[i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        for x in a[i:]:
            res += x
        return res
    half = n // 2
    half -= half % 8
    return _numpy_pairwise(a[:half]) + _numpy_pairwise(a[half:])


def test_numpy_1d_sum_is_pairwise_over_the_whole_length() -> None:
    """np.add.reduce of 1-D float64 is 0 + NumPy's pairwise tree over all n, not a[0] + the rest."""
    rng = np.random.default_rng(3)
    for n in [*range(1, 260), 1000, 1023, 8193, 70001]:
        a = rng.random(n) * 10.0 ** rng.integers(-8, 8, n)
        assert np.add.reduce(a) == _numpy_pairwise(a), n


def test_numpy_axis0_sum_is_row_by_row_except_one_column() -> None:
    """Axis 0 of a C-ordered (n, k ≥ 2) array adds row by row; (n, 1) is reduced as 1-D (pairwise)."""
    rng = np.random.default_rng(4)
    for k in (1, 2, 3, 6, 22):
        for n in (1, 2, 9, 129, 1000, 100003):
            a = rng.random((n, k)) * 10.0 ** rng.integers(-8, 8, (n, k))
            expected = a[0].copy()
            if k == 1:
                expected = np.array([_numpy_pairwise(a[:, 0])])
            else:
                for row in a[1:]:
                    expected = expected + row
            assert np.array_equal(np.add.reduce(a, axis=0), expected), (n, k)
            assert np.array_equal(a.mean(axis=0), expected / n), (n, k)


def test_pairwise_sum_replays_numpy_from_the_scratch_table(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """pairwise_sum over a scratch table's rows equals np.add.reduce of each column, any range, any leaf size."""
    rng = np.random.default_rng(5)
    data = rng.random((50021, 3)) * 10.0 ** rng.integers(-8, 8, (50021, 3))
    table = ScratchTable(3, tmp_path)
    for a in range(0, len(data), 4099):
        table.append(data[a:a + 4099])
    for leaf in (8 * 1, 8 * 100, 8 * 4096, 1 << 22):
        monkeypatch.setattr(metrics_online, "LEAF_BYTES", leaf)
        for lo, hi in ((0, len(data)), (17, 40000), (12000, 12001), (5, 5)):
            expected = [np.add.reduce(np.ascontiguousarray(data[lo:hi, j])) for j in range(3)]
            assert np.array_equal(pairwise_sum(table, lo, hi), expected), (leaf, lo, hi)
    table.close()


def _open_in(directory: Path) -> list[str]:
    """Targets of this process's open files in ``directory`` (an unlinked file shows as '… (deleted)')."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(directory)):
            out.append(target)
    return out


def test_memory_is_flat_and_the_scratch_file_grows_then_goes(tmp_path: Path) -> None:
    """Over a long feed RAM stays flat while the scratch file grows by 8·(4 + p) B per step; close() removes it."""
    rng = np.random.default_rng(6)
    p, block, windows = 4, 1000, 300
    source = synthetic_trace(block, p, rng)
    empty = synthetic_desired()
    acc = MetricsAccumulator(ur5(), source.parameter_names, source.theta_min, source.theta_max,
                             rate=1000.0, steps=block * windows, ideal_sensing=True, scratch_dir=tmp_path)
    window = trace_window(source, 0, block)
    tracemalloc.start()
    peaks = []
    for i in range(windows):
        window.k0 = i * block
        window.t[:] = source.t + i  # times keep increasing
        window.theta_hat[:] = source.theta_hat * (1 + 1e-3 * i)
        acc.add(window, InputWindow(i * block, empty, window.theta_true, window.d), block)
        if i in (20, windows - 1):
            peaks.append(tracemalloc.get_traced_memory()[0])
    acc.result()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peaks[1] - peaks[0] < 64 * 1024, peaks  # 280 windows later: no growth beyond noise
    assert peak < 16 * 2**20  # the read-back's leaves are bounded too (LEAF_BYTES)
    assert acc.scratch_bytes == 8 * (4 + p) * block * windows - 8  # one torque step fewer than steps
    assert os.listdir(tmp_path) == [] and len(_open_in(tmp_path)) == 4  # unlinked from the start: e, τ, Δτ, θ
    acc.close()
    assert _open_in(tmp_path) == []


def test_scratch_file_goes_on_error_too(tmp_path: Path) -> None:
    """A failing add (ideal_sensing claimed, measured state differs) inside ``with`` releases the scratch file."""
    rng = np.random.default_rng(7)
    tr = synthetic_trace(100, 2, rng)
    tr.q_meas[50] += 1e-3
    empty = synthetic_desired()
    with pytest.raises(ValueError, match="measured state differs"), MetricsAccumulator(
            ur5(), tr.parameter_names, tr.theta_min, tr.theta_max,
            rate=1000.0, steps=100, ideal_sensing=True, scratch_dir=tmp_path) as acc:
        acc.add(trace_window(tr, 0, 40), InputWindow(0, empty, tr.theta_true[:40], tr.d[:40]), 40)
        assert _open_in(tmp_path)
        acc.add(trace_window(tr, 40, 100), InputWindow(40, empty, tr.theta_true[40:], tr.d[40:]), 60)
    assert _open_in(tmp_path) == []


@pytest.mark.parametrize(("name", "where"), [("identification-noisy", "fk_errors"),
                                             ("identification-noisy", "relative_parameter_errors"),
                                             ("pick-place", "torque_rows"), ("pick-place", "on_bound")])
def test_an_add_interrupted_by_ctrl_c_can_be_made_again(name: str, where: str,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C inside add() leaves the accumulator as before the call: handing the window again gives the bits."""
    result = run(**SCENARIOS[name])
    trace, desired = result.trace, result.desired
    n = trace.steps_done
    original = getattr(metrics_online, where)
    calls = {"n": 0}

    def interrupted(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3:  # the third window, after the tables exist and the first write
            raise KeyboardInterrupt
        return original(*args, **kwargs)
    monkeypatch.setattr(metrics_online, where, interrupted)
    with accumulator(result, trace) as acc:
        for k in range(0, n, 333):
            k1 = min(n, k + 333)
            try:
                acc.add(trace_window(trace, k, k1), input_window(trace, desired, k, k1), k1 - k)
            except KeyboardInterrupt:
                acc.add(trace_window(trace, k, k1), input_window(trace, desired, k, k1), k1 - k)
        got = acc.result().to_dict()
    assert calls["n"] > 3  # the interruption happened, and the run went on
    reference = result.metrics.to_dict()
    assert [key for key in reference if not same(got[key], reference[key])] == []


def test_windows_must_be_contiguous_and_inside_the_run() -> None:
    """A gap, inputs of other steps or too few, rows past the run's steps and a broken Γ = 0 promise are refused."""
    rng = np.random.default_rng(8)
    tr = synthetic_trace(100, 2, rng)
    empty = synthetic_desired()

    def fresh(**kw: Any) -> MetricsAccumulator:
        return MetricsAccumulator(ur5(), tr.parameter_names, tr.theta_min, tr.theta_max,
                                  rate=1000.0, steps=100, ideal_sensing=True, **kw)
    with fresh() as acc, pytest.raises(ValueError, match="never added"):
        acc.add(trace_window(tr, 10, 20), InputWindow(10, empty, tr.theta_true[10:20], tr.d[10:20]), 10)
    with fresh() as acc, pytest.raises(ValueError, match="its inputs at step 5"):
        acc.add(trace_window(tr, 0, 20), InputWindow(5, empty, tr.theta_true[5:25], tr.d[5:25]), 20)
    with fresh() as acc, pytest.raises(ValueError, match="past the run"):
        acc.add(trace_window(tr, 0, 100, spare=5), InputWindow(0, empty, tr.theta_true, tr.d), 105)
    noisy = run(**SCENARIOS["identification-noisy"])
    with accumulator(noisy, noisy.trace) as acc, pytest.raises(ValueError, match="not up to step 19"):
        acc.add(trace_window(noisy.trace, 0, 20), input_window(noisy.trace, noisy.desired, 0, 10), 20)
    with fresh(adapting=False) as acc, pytest.raises(ValueError, match="θ̂ changed"):
        acc.add(trace_window(tr, 0, 100), InputWindow(0, empty, tr.theta_true, tr.d), 100)


def test_promised_constant_theta_stores_no_relative_errors() -> None:
    """adapting=False (no θ̂ or Γ = 0): 32 B per step of scratch and compute_metrics' bits."""
    rng = np.random.default_rng(9)
    tr = synthetic_trace(500, 3, rng, adapting=False)
    empty = synthetic_desired()
    with MetricsAccumulator(ur5(), tr.parameter_names, tr.theta_min, tr.theta_max,
                            rate=1000.0, steps=500, ideal_sensing=True, adapting=False) as acc:
        acc.add(trace_window(tr, 0, 500), InputWindow(0, empty, tr.theta_true, tr.d), 500)
        assert acc.scratch_bytes == 32 * 500 - 8
        got = acc.result().to_dict()
    reference = compute_metrics(ur5(), tr, empty).to_dict()
    assert [key for key in reference if not same(got[key], reference[key])] == []


def test_no_steps_gives_the_empty_metrics() -> None:
    """An accumulator fed nothing gives compute_metrics' result for a run of 0 steps."""
    tr = synthetic_trace(10, 2, np.random.default_rng(10))
    with MetricsAccumulator(ur5(), tr.parameter_names, tr.theta_min, tr.theta_max,
                            rate=1000.0, steps=10, ideal_sensing=True) as acc:
        got = acc.result().to_dict()
    assert same(got, compute_metrics(ur5(), replace(tr, steps_done=0), synthetic_desired()).to_dict())
