"""Streamed per-step inputs: the reference by block, the truth profiles by window, the
controllers' and plants' own row fetches and ``Prepared.inputs`` give the bits of the whole arrays."""

from __future__ import annotations

import glob
import os
import tracemalloc
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

import darc_cli.plants.truth as truth
import darc_cli.reference as reference
import darc_cli.reference_cache as reference_cache
import darc_cli.simulation as simulation
from darc_cli import native
from darc_cli.config import resolve_config
from darc_cli.errors import DarcError
from darc_cli.loop import run_loop
from darc_cli.plants.truth import (
    Draws,
    Truth,
    attached_steps,
    column_std,
    disturbance_profile,
    random_streams,
    sensing,
    true_parameters,
)
from darc_cli.reference import (
    BLOCK,
    DesiredTrajectory,
    ReferenceInfeasible,
    ReferenceStream,
    compute_desired,
    desired_trajectory,
    reference_for,
    reference_stream,
)
from darc_cli.robot import load_robot
from darc_cli.simulation import prepare
from darc_cli.window import desired_rows

SCENARIOS = sorted(Path(p).stem for p in glob.glob(str(Path(__file__).resolve().parents[1] / "scenarios" / "*.toml")))


@pytest.fixture
def streamed(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every reference streams (none held whole) and truth windows are 1000 steps (odd against 2048)."""
    monkeypatch.setattr(reference, "WHOLE_MAX_BYTES", 0)
    monkeypatch.setattr(simulation, "WHOLE_MAX_BYTES", 0)
    monkeypatch.setattr(truth, "TRUTH_WINDOW", 1000)
    monkeypatch.setattr(truth, "CHECKPOINT", 3000)
    monkeypatch.setenv(reference_cache.CACHE_ENV, "off")
    monkeypatch.setattr(reference, "HELD", {})


def partitions(n: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Windows covering [0, n): random sizes (odd ones, size 1), then the 1000 and 2048 boundaries crossed."""
    cuts, k = [], 0
    while k < n:
        size = int(rng.choice([1, 3, 7, 999, 1001, 2047, 2049, int(rng.integers(1, 3000))]))
        cuts.append((k, min(n, k + size)))
        k += size
    return [*cuts, (995, 1005), (2040, 2060), (4090, 4100), (0, n)]


def same(a: DesiredTrajectory, b: DesiredTrajectory) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(DesiredTrajectory)
               if isinstance(getattr(a, f.name), np.ndarray))


def test_column_std_from_windows_is_numpy_std_to_the_last_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The two-pass std over regenerated filtered draws equals x.std(axis=0) of the whole draw, bit for bit."""
    from scipy import signal

    monkeypatch.setattr(truth, "TRUTH_WINDOW", 1000)
    b, a = signal.butter(2, 0.004)
    for n in (1, 2, 999, 1000, 1001, 2048, 7919):
        whole = signal.lfilter(b, a, np.random.default_rng(n).standard_normal((n, 6)), axis=0)
        draws = Draws(np.random.default_rng(n), n, (b, a))
        assert np.array_equal(column_std(draws, n), whole.std(axis=0)), n
        assert np.array_equal(draws.rows(0, n), whole)
        assert np.array_equal(draws.rows(n // 3, n - n // 5), whole[n // 3 : n - n // 5])  # a backward seek


def test_reference_blocks_are_the_whole_computation_bit_for_bit(streamed: None) -> None:
    """Any partition of a streamed reference (3 blocks, IK carried, one row of look-ahead) equals compute_desired."""
    robot = load_robot("ur5")
    traj, _ = reference_for(robot, "lissajous")
    steps = 2 * BLOCK + 500
    whole, bad = compute_desired(robot, traj.sample(np.arange(steps) / 1000.0), "payload+friction")
    assert bad is None
    stream = reference_stream(robot, "lissajous", 1000.0, steps / 1000.0, "payload+friction")
    assert isinstance(stream, ReferenceStream)
    for k0, k1 in partitions(steps, np.random.default_rng(1)):
        assert same(stream.rows(k0, k1), desired_rows(whole, k0, k1)), (k0, k1)
    assert stream.held_blocks <= reference.KEEP_BLOCKS
    assert same(stream.whole(), whole)
    assert np.array_equal(stream.path(7), whole.p_d[::7]) and np.array_equal(stream.path(1), whole.p_d)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_inputs_by_window_are_the_whole_arrays_for_every_scenario(scenario: str, streamed: None) -> None:
    """Prepared.inputs over random windows, the plant's truth windows and the noise: the whole arrays' bits."""
    cfg, robot = resolve_config(None, {"scenario": scenario, "duration": 4.5, "seed": 3})
    steps = cfg.steps()
    prep = prepare(cfg, robot)
    assert isinstance(prep.reference, ReferenceStream)
    desired = compute_desired(robot, reference_for(robot, cfg.trajectory)[0].sample(np.arange(steps) / cfg.rate),
                              cfg.controller.parameters)[0]
    rng_d, rng_s = random_streams(cfg.seed)
    d = disturbance_profile(cfg.disturbance, cfg.rate, steps, rng_d)
    theta = true_parameters(robot, cfg, prep.parameter_names, steps)
    noise = sensing(cfg.sensing, steps, rng_s, cfg.dt).velocity_noise
    for k0, k1 in partitions(steps, np.random.default_rng(len(scenario))):
        w = prep.inputs(k0, k1)
        assert w.k0 == k0 and w.k1 == k1 and w.desired.t[0] == k0 / cfg.rate
        assert same(w.desired, desired_rows(desired, k0, k1)), (k0, k1)
        assert np.array_equal(w.d, d[k0:k1]) and np.array_equal(w.theta_true, theta[k0:k1]), (k0, k1)
    t: Truth = prep.plant.truth  # type: ignore[attr-defined]
    for k in (0, 999, 1000, 2500, steps - 1, 1):  # forward, then back to the start
        win = t.window_at(k)
        rows = slice(win.k0, win.k0 + win.d.shape[0])
        assert np.array_equal(win.noise, noise[rows]) and np.array_equal(win.attached, attached_steps(cfg, steps)[rows])
        assert np.array_equal(win.wrench_on, np.any(d[rows], axis=1))
    assert np.array_equal(prep.wrench, d) and np.array_equal(prep.theta_true, theta)
    assert np.array_equal(prep.sensing.velocity_noise, noise) and same(prep.desired, desired)
    assert np.array_equal(prep.desired_path(5), desired.p_d[::5])


def test_random_disturbance_sources_by_window_are_the_whole_profile(streamed: None) -> None:
    """kind = random plus random, sine and step sources, drawn by window: disturbance_profile's bits."""
    cfg, _ = resolve_config(None, {"scenario": "disturbance", "duration": 7.3, "seed": 11, "disturbance": {
        "sources": [{"kind": "random", "wrench": [1, 2, 3, 0.1, 0.2, 0.3], "bandwidth": 5.0},
                    {"kind": "sine", "wrench": [1, 0, 0, 0, 0, 0], "frequency": 1.3, "start": 0.5},
                    {"kind": "step", "wrench": [0, 0, 4, 0, 0, 0], "start": 2.0, "duration": 1.0}]}})
    steps = cfg.steps()
    whole = disturbance_profile(cfg.disturbance, cfg.rate, steps, random_streams(cfg.seed)[0])
    t = Truth(cfg)
    for k0, k1 in partitions(steps, np.random.default_rng(2)):
        assert np.array_equal(t.d_window_rows(k0, k1), whole[k0:k1]), (k0, k1)
    assert np.array_equal(t.d_rows(0, steps), whole)


@pytest.mark.parametrize("kind", ["darc", "computed-torque", "pd"])
def test_a_loop_on_streamed_rows_gives_the_trace_of_whole_rows(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same run with the reference and truth held whole and streamed (compiled and Python steps): same trace."""
    overrides = {"scenario": "disturbance", "duration": 4.5, "controller": {"kind": kind}}
    monkeypatch.setenv(reference_cache.CACHE_ENV, "off")

    def trace(**patch: int) -> dict[str, np.ndarray]:
        with pytest.MonkeyPatch.context() as mp:
            for name, value in patch.items():
                for module in (reference, simulation, truth):
                    if hasattr(module, name):
                        mp.setattr(module, name, value)
            mp.setattr(reference, "HELD", {})
            prep = prepare(overrides)
            held = isinstance(prep.reference, ReferenceStream)
            tr = run_loop(prep.controller, prep.plant, prep.config.steps(), prep.config.rate, prep.inputs,
                          max_position_error=1.0, max_rotation_error=1.0)
            assert held == bool(patch)
            return tr.arrays()

    whole = trace()
    for arrays in (trace(WHOLE_MAX_BYTES=0, TRUTH_WINDOW=777), ):
        assert all(np.array_equal(arrays[k], whole[k]) for k in whole), [k for k in whole
                                                                        if not np.array_equal(arrays[k], whole[k])]
    if kind == "darc":
        with native.python_only():
            slow_whole = trace()
            slow_streamed = trace(WHOLE_MAX_BYTES=0, TRUTH_WINDOW=777)
        assert all(np.array_equal(slow_streamed[k], slow_whole[k]) for k in slow_whole)


def test_a_host_restarting_at_zero_gets_the_first_rows_again(streamed: None) -> None:
    """controller(t, q, v) past two blocks, then from t = 0 again: the torques of a fresh controller."""
    prep = prepare({"scenario": "payload", "duration": 5.0, "controller": {"kind": "computed-torque"}})
    fresh = prepare({"scenario": "payload", "duration": 5.0, "controller": {"kind": "computed-torque"}})
    c, q, v = prep.controller, prep.q0, prep.v0
    late = [c(k * c.dt, q, v) for k in (100, 2047, 2048, 4500, 4999)]
    c.reset()
    for k in (0, 1, 2047, 2048):
        assert np.array_equal(c(k * c.dt, q, v), fresh.controller(k * c.dt, q, v))
    assert np.array_equal(late[-1], fresh.controller(4999 * c.dt, q, v))
    plant = prep.plant  # a plant stepped past a window and reset steps the first window's rows again
    first = []
    for _ in range(2):
        plant.reset()
        for k in (0, 1, 1500, 2):
            plant.step(k, np.zeros(6))
        first.append(plant.q.copy())
    assert np.array_equal(first[0], first[1])


def _held_bytes(prep: simulation.Prepared) -> int:
    """Bytes of the arrays the prepared run holds for its per-step inputs (reference, truth, controller rows)."""
    seen: set[int] = set()

    def size(obj: object, depth: int = 0) -> int:
        if id(obj) in seen or depth > 6:
            return 0
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            return obj.nbytes if obj.base is None else size(obj.base, depth + 1)
        if isinstance(obj, dict):
            return sum(size(v, depth + 1) for v in obj.values())
        if isinstance(obj, list | tuple):
            return sum(size(v, depth + 1) for v in obj)
        if hasattr(obj, "__dict__") and type(obj).__module__.startswith("darc_cli"):
            return sum(size(v, depth + 1) for v in vars(obj).values())
        if hasattr(obj, "__dataclass_fields__"):
            return sum(size(getattr(obj, f), depth + 1) for f in obj.__dataclass_fields__)
        return 0

    return size(prep)


def test_a_long_prepared_run_holds_the_memory_of_a_short_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """600 s and 3600 s prepared (random wrench, noise): a few blocks computed, the same bytes held, bounded."""
    monkeypatch.setenv(reference_cache.CACHE_ENV, "off")
    held, peaks = {}, {}
    for duration in (600.0, 3600.0):
        tracemalloc.start()
        prep = prepare({"scenario": "disturbance", "duration": duration, "rate": 500.0})
        peaks[duration] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        stream = prep.reference
        assert isinstance(stream, ReferenceStream) and stream.computed <= 1
        for k0 in range(0, 5 * BLOCK, 1000):  # the loop's windows across five blocks
            prep.inputs(k0, k0 + 1000)
            prep.controller.update(k0, k0 / 500.0, prep.q0, prep.v0)
            prep.plant.step(k0, np.zeros(6))
        held[duration] = _held_bytes(prep)
    assert held[3600.0] == held[600.0] < 40 * 2**20, held
    assert peaks[3600.0] < peaks[600.0] + 2**20, peaks  # no array grows with the duration


def test_an_infeasible_sample_late_in_a_streamed_run_raises_reference_infeasible(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A path that leaves the workspace after 4 s: held whole it is refused up front; streamed, prepare
    succeeds and the block before the bad sample raises ReferenceInfeasible with the same message."""
    monkeypatch.setenv(reference_cache.CACHE_ENV, "off")
    spec = tmp_path / "away.toml"
    spec.write_text('kind = "point-to-point"\nname = "away"\n'
                    '[[moves]]\noffset = [0.02, 0.0, 0.0]\nrotvec = [0.0, 0.0, 0.0]\nduration = 5.0\n'
                    '[[moves]]\noffset = [1.5, 0.0, 0.0]\nrotvec = [0.0, 0.0, 0.0]\nduration = 4.0\n', encoding="utf-8")
    config = {"scenario": "nominal", "trajectory": str(spec), "duration": 9.0}
    with pytest.raises(DarcError) as whole:
        prepare(config)
    assert isinstance(whole.value, ReferenceInfeasible) and whole.value.time > 2 * BLOCK / 1000.0
    monkeypatch.setattr(simulation, "WHOLE_MAX_BYTES", 0)
    prep = prepare(config)  # the first blocks are feasible
    with pytest.raises(ReferenceInfeasible) as late:
        for k0 in range(0, prep.config.steps(), 1000):
            prep.inputs(k0, k0 + 1000)
    assert str(late.value) == str(whole.value) and "\n" not in str(late.value)
    assert k0 <= whole.value.time * 1000.0 < k0 + 1000 + BLOCK
    with pytest.raises(ReferenceInfeasible):
        for k in range(0, prep.config.steps(), 100):
            prep.controller.update(k, k / 1000.0, prep.q0, prep.v0)


def test_the_disk_cache_by_block_is_reused_by_a_second_run(private_cache: Path, streamed: None,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """A streamed reference writes one file per block; a second stream (a fresh process) loads every block."""
    monkeypatch.setenv(reference_cache.CACHE_ENV, str(private_cache))
    robot = load_robot("ur5")
    first = reference_stream(robot, "circle", 1000.0, 5.0, "payload")
    assert isinstance(first, ReferenceStream)
    a = first.rows(0, 5000)
    assert first.computed == 3 and first.loaded == 0
    assert len(list(private_cache.glob(f"{first.key}/b*.npz"))) == 3
    second = reference_stream(robot, "circle", 1000.0, 5.0, "payload")
    assert isinstance(second, ReferenceStream)
    assert same(second.rows(0, 5000), a) and second.computed == 0 and second.loaded == 3
    monkeypatch.setattr(reference, "WHOLE_MAX_BYTES", 2**30)
    assert same(desired_trajectory(robot, "circle", 1000.0, 5.0, "payload"), a)  # the whole from the same files
    assert os.environ[reference_cache.CACHE_ENV] == str(private_cache)


def test_a_stream_prunes_the_cache_once_per_prune_every_bytes_not_per_block(
    private_cache: Path, streamed: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Pruning walks the whole cache (hundreds of entries at its size): a stream prunes on its first
    block saved and then once per PRUNE_EVERY_BYTES, and what it drops on the first is what prune drops."""
    monkeypatch.setenv(reference_cache.CACHE_ENV, str(private_cache))
    calls: list[Path] = []
    monkeypatch.setattr(reference, "prune", lambda folder, keep: (calls.append(keep),
                                                                  reference_cache.prune(folder, keep)))
    old = private_cache / "0old" / "b000000.npz"
    old.parent.mkdir(parents=True)
    old.write_bytes(bytes(1000))
    os.utime(old, (0, 0))
    monkeypatch.setattr(reference_cache, "CACHE_MAX_BYTES", 1)  # only the stream's own blocks are kept
    robot = load_robot("ur5")
    stream = reference_stream(robot, "circle", 1000.0, 20.0, "payload")
    assert isinstance(stream, ReferenceStream)
    stream.rows(0, 20000)
    assert stream.computed == stream.blocks == 10 and calls == [private_cache / stream.key]  # one walk
    assert not old.exists() and len(list((private_cache / stream.key).glob("b*.npz"))) == 10
    block = (private_cache / stream.key / "b000001.npz").stat().st_size
    monkeypatch.setattr(reference, "PRUNE_EVERY_BYTES", int(2.5 * block))
    calls.clear()
    again = reference_stream(robot, "circle", 1000.0, 20.4, "payload")  # another key, blocks of that size
    assert isinstance(again, ReferenceStream)
    again.rows(0, 20400)
    assert len(calls) == 4  # blocks 0, 3, 6 and 9: the cache overshoots by at most PRUNE_EVERY_BYTES
    assert not (private_cache / stream.key).exists() or not list((private_cache / stream.key).glob("*.npz"))


STREAMED_GOLDEN = """
import runpy, sys
import darc_cli.plants.truth as T, darc_cli.reference as R, darc_cli.simulation as S
R.WHOLE_MAX_BYTES = S.WHOLE_MAX_BYTES = 0
T.TRUTH_WINDOW, T.CHECKPOINT = 777, 2331
sys.argv = ["make_golden.py", "--out", sys.argv[1]]
runpy.run_path({script!r}, run_name="__main__")
"""


@pytest.mark.process
def test_golden_runs_streamed_are_the_whole_runs_bit_for_bit(tmp_path: Path, golden_now: dict) -> None:
    """Every golden case (all scenarios and controllers, summary metrics and run.mcap) with every reference
    streamed by block and truth windows of 777 steps: this machine's whole runs exactly, and so the golden."""
    from tests.golden_helpers import GOLDEN, SCRIPT, difference, golden, run_script

    if not native.available():
        pytest.skip("the golden was made with the compiled plant step")
    now = run_script(tmp_path / "streamed.json", code=STREAMED_GOLDEN.format(script=str(SCRIPT)))
    assert sorted(now["cases"]) == sorted(GOLDEN["cases"])
    for case, whole in golden_now["cases"].items():
        assert difference(whole, now["cases"][case], None) is None, case
    rtol = golden.rtol_between(GOLDEN, now)
    for case, expected in GOLDEN["cases"].items():
        assert difference(expected, now["cases"][case], rtol) is None, case


def test_a_campaign_shares_a_long_reference_block_by_block(
    private_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """share_reference writes a reference too large to hold whole into the disk cache block by block,
    without holding it whole; the runs' streams then load every block."""
    monkeypatch.setattr(reference, "WHOLE_MAX_BYTES", 0)
    robot = load_robot("ur5")
    reference.share_reference(robot, "circle", 1000.0, 5.0, "payload")
    assert not reference.HELD
    stream = reference_stream(robot, "circle", 1000.0, 5.0, "payload")
    assert isinstance(stream, ReferenceStream)
    assert len(list(private_cache.glob(f"{stream.key}/b*.npz"))) == stream.blocks == 3
    stream.rows(0, 5000)
    assert stream.computed == 0 and stream.loaded == 3


def test_the_mujoco_plant_steps_the_same_bits_window_by_window(monkeypatch: pytest.MonkeyPatch) -> None:
    """MuJoCo with a random wrench, noise and a pick/place payload: 333-step truth windows, the trajectory
    of one window holding the whole run."""
    pytest.importorskip("mujoco")
    from darc_cli.plants import build_plant

    cfg, robot = resolve_config(None, {"scenario": "payload-change", "duration": 2.0, "plant": {
        "engine": "mujoco", "payload": {"pick_time": 0.4, "place_time": 1.3}},
        "disturbance": {"kind": "random", "wrench": [5, 5, 5, 0.3, 0.3, 0.3]}, "sensing": {"velocity_noise": 1e-3}})

    def run(window: int) -> list[np.ndarray]:
        monkeypatch.setattr(truth, "TRUTH_WINDOW", window)
        plant = build_plant(robot, cfg, q0=robot.q_home)
        rows = []
        for k in range(cfg.steps()):
            q, v = plant.measure(k)
            rows.append(np.concatenate((q, v)))
            plant.step(k, np.zeros(6))
        return rows

    assert all(np.array_equal(a, b) for a, b in zip(run(16384), run(333), strict=True))
