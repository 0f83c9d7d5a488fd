"""Run metrics accumulated window by window: the bits of :func:`metrics.compute_metrics`
on the whole trace, in memory that does not grow with the run.

What is exact, and how (NumPy ≥ 2, float64; each claim has a test in tests/test_metrics_online.py):

- maxima, final values, counts (saturation, steps on a bound), the settle times' last step outside
  the tolerance: exact in any order, carried from window to window;
- means along axis 0 of a C-ordered (n, k ≥ 2) array (RMS per axis and per joint, the last
  quarter's mean relative error): NumPy adds row by row, so the running sum is continued row by
  row (the carried sum stacked on top of the next window's rows);
- 1-D means (|e_p|², |e_r|², |τ|², |τ_k+1 − τ_k|² (the previous window's last τ row carried),
  and the last quarter of a single parameter, whose (n, 1)
  array NumPy reduces as 1-D): NumPy sums pairwise, ``0 + pairwise(x, n)`` with blocks of 8
  lanes up to 128 and splits at ``n/2`` rounded down to a multiple of 8, a tree that depends on the
  final n, unknown until the run stops. These per-step series (and, while θ̂ adapts, the relative
  parameter errors of every step, for the last quarter) go to an unlinked scratch file, read back
  at :meth:`MetricsAccumulator.result` by the same tree in bounded chunks; 8·(4 + p) bytes per step
  (p parameters, 0 when θ̂ does not adapt). The file has no name (it vanishes with the process,
  even a killed one); :meth:`~MetricsAccumulator.close` releases it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from types import TracebackType

import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.identification import settle_time
from darc_cli.loop import Trace
from darc_cli.metrics import (
    CONVERGENCE_TOLERANCES,
    Metrics,
    Totals,
    convergence_from,
    error_rows,
    final_parameter_errors,
    fk_errors,
    last_quarter_start,
    metrics_from_totals,
    on_bound,
    relative_parameter_errors,
    run_duration,
    sensing_is_ideal,
    settle_window,
    torque_rows,
    torque_step_rows,
)
from darc_cli.robot import Robot
from darc_cli.window import InputWindow, desired_rows

__all__ = ["LEAF_BYTES", "MetricsAccumulator", "ScratchTable", "SettleTracker", "pairwise_sum"]

#: a pairwise subtree at most this large (bytes) is read back whole and summed by NumPy itself
LEAF_BYTES = 1 << 22


class ScratchTable:
    """An append-only (rows, width) float64 table in an unlinked temporary file."""

    def __init__(self, width: int, directory: str | Path | None) -> None:
        self.width, self.rows = width, 0
        self._file = tempfile.TemporaryFile(prefix="darc-metrics-", dir=directory, buffering=0)
        # unnamed, so an OSError would name no file: say where it is (a full disk names the run folder)
        self._where = f"{directory or tempfile.gettempdir()}/(the metrics' unnamed scratch file)"

    def append(self, block: np.ndarray) -> None:
        """Rows after the last counted one: written at their offset, so an append cut short (Ctrl-C)
        and made again overwrites what it left."""
        data = memoryview(np.ascontiguousarray(block, dtype=np.float64)).cast("B")
        at = 8 * self.width * self.rows
        while data:  # a write may be partial
            try:
                done = os.pwrite(self._file.fileno(), data, at)
            except OSError as err:
                raise OSError(err.errno, err.strerror, self._where) from err
            data, at = data[done:], at + done
        self.rows += len(block)

    def read(self, lo: int, hi: int) -> np.ndarray:
        """Rows ``[lo, hi)``."""
        size, at = 8 * self.width, 8 * self.width * lo
        parts, want = [], size * (hi - lo)
        while want:
            part = os.pread(self._file.fileno(), want, at)
            if not part:
                raise OSError("the metrics scratch file is shorter than what was written to it")
            parts.append(part)
            at, want = at + len(part), want - len(part)
        return np.frombuffer(b"".join(parts), dtype=np.float64).reshape(hi - lo, self.width)

    @property
    def bytes(self) -> int:
        return 8 * self.width * self.rows

    def close(self) -> None:
        self._file.close()


def pairwise_sum(table: ScratchTable, lo: int, hi: int) -> np.ndarray:
    """(width,) ``np.add.reduce(x[lo:hi, j])`` of each column ``j``, bit for bit, read back by
    NumPy's own pairwise tree (subtrees up to :data:`LEAF_BYTES` summed by NumPy on a copy)."""
    n = hi - lo
    if n <= 128 or 8 * table.width * n <= LEAF_BYTES:  # NumPy's own leaves are at most 128
        return np.add.reduce(np.ascontiguousarray(table.read(lo, hi).T), axis=1)
    half = n // 2
    half -= half % 8
    return pairwise_sum(table, lo, lo + half) + pairwise_sum(table, lo + half, hi)


def _rowwise_sum(table: ScratchTable, lo: int, hi: int) -> np.ndarray:
    """(width,) ``np.add.reduce(x[lo:hi], axis=0)`` for width ≥ 2: row by row, as NumPy does."""
    chunk = max(1, LEAF_BYTES // (8 * table.width))
    total = np.add.reduce(table.read(lo, min(hi, lo + chunk)), axis=0)
    for a in range(lo + chunk, hi, chunk):
        total = np.add.reduce(np.vstack([total[None, :], table.read(a, min(hi, a + chunk))]), axis=0)
    return total


def _column_sum(table: ScratchTable, lo: int, hi: int) -> np.ndarray:
    """NumPy's axis-0 sum of rows ``[lo, hi)``: an (n, 1) array is reduced as 1-D (pairwise)."""
    return pairwise_sum(table, lo, hi) if table.width == 1 else _rowwise_sum(table, lo, hi)


class _ErrorStream:
    """The pose-error terms of one source of ``e`` (the controller's, or FK of the true q)."""

    def __init__(self, directory: str | Path | None) -> None:
        self.table = ScratchTable(2, directory)  # |e_p|², |e_r|² per step
        self.pos2_sum: np.ndarray | None = None
        self.norm_max = self.rot_max = -np.inf
        self.abs_pos_max = np.full(3, -np.inf)
        self.norm_final, self.abs_pos_final = np.nan, np.full(3, np.nan)

    def add(self, e: np.ndarray) -> None:
        rows = error_rows(e)
        self.table.append(np.column_stack([rows.p2, rows.r2]))
        self.pos2_sum = _continue_sum(self.pos2_sum, rows.pos2)
        self.norm_max = np.maximum(self.norm_max, rows.norm.max())
        self.rot_max = np.maximum(self.rot_max, rows.rot_norm.max())
        self.abs_pos_max = np.maximum(self.abs_pos_max, rows.abs_pos.max(axis=0))
        self.norm_final, self.abs_pos_final = rows.norm[-1], rows.abs_pos[-1]


def _continue_sum(total: np.ndarray | None, rows: np.ndarray) -> np.ndarray:
    """The axis-0 sum of the rows so far continued over ``rows`` (m, k ≥ 2), in NumPy's row order."""
    if total is None:
        return np.add.reduce(rows, axis=0)
    return np.add.reduce(np.vstack([total[None, :], rows]), axis=0)


class SettleTracker:
    """The settle times of a per-step error series fed block by block (rows: steps, columns: ``names``): per
    tolerance, the first time after which a column stays within it until the end, None unless that lasts
    :func:`~darc_cli.metrics.settle_window` (:func:`darc_cli.identification.settle_times` on the whole series,
    in memory that does not grow with the run)."""

    def __init__(self, names: tuple[str, ...], tolerances: tuple[float, ...] = CONVERGENCE_TOLERANCES) -> None:
        self.names, self.tolerances = tuple(names), tuple(tolerances)
        p, k = len(self.names), len(self.tolerances)
        self.n = 0
        self._t: list[float] = []  # the first two times
        self._t_end = 0.0
        self._tols = np.array(self.tolerances)
        self._last_out = np.full((k, p), -1, dtype=np.int64)  # last step outside, per tolerance
        self._start = np.full((k, p), np.nan)  # the time of the step after it
        self._pending = np.zeros((k, p), dtype=bool)  # that step is in the next window

    def add(self, t: np.ndarray, error: np.ndarray) -> None:
        """The next ``len(t)`` steps: their times and (len(t), p) errors."""
        if not len(t):
            return
        if len(self._t) < 2:
            self._t.extend(float(x) for x in t[: 2 - len(self._t)])
        self._t_end = float(t[-1])
        self._start[self._pending] = t[0]
        self._pending[:] = False
        outside = ~(error[:, None, :] <= self._tols[None, :, None])  # (m, tolerances, p); NaN is outside
        hit = outside.any(axis=0)
        last = len(t) - 1 - np.argmax(outside[::-1], axis=0)
        self._last_out[hit] = self.n + last[hit]
        after = last + 1
        self._start[hit] = np.where(after < len(t), t[np.minimum(after, len(t) - 1)], np.nan)[hit]
        self._pending[hit] = (after >= len(t))[hit]
        self.n += len(t)

    def times(self) -> dict[float, dict[str, float | None]]:
        """Tolerance → parameter → settle time (s) of the steps added so far."""
        n = self.n
        window = settle_window(n, np.array(self._t))
        settle: dict[float, dict[str, float | None]] = {}
        for j, tol in enumerate(self.tolerances):
            settle[tol] = {}
            for i, name in enumerate(self.names):
                last = int(self._last_out[j, i])
                start = self._t[0] if last < 0 else (float(self._start[j, i]) if last + 1 < n else None)
                settle[tol][name] = settle_time(start, self._t_end, window)
        return settle


class MetricsAccumulator:
    """:class:`~darc_cli.metrics.Metrics` of a run fed window by window, equal to the last bit to
    :func:`~darc_cli.metrics.compute_metrics` on the whole trace of the steps fed (a run stopped
    at any step included). Memory O(window + log steps); see the module docstring for the scratch file.

    ``ideal_sensing`` is the plant's: then the controller's ``e`` is the true error; else ``e`` is
    recomputed by FK from the true ``q`` per row (and the controller's kept as well while the rows
    show measured = true, as compute_metrics decides from the data). ``adapting=False`` promises
    θ̂ stays at θ̂(0) (no θ̂, or Γ = 0): the relative errors are then not stored. ``rate, steps``
    are the run's plan (no window may pass ``steps``); the times themselves are read from the trace,
    as compute_metrics reads them. Use it as a context manager, or call :meth:`close`.
    """

    def __init__(self, robot: Robot, parameter_names: tuple[str, ...], theta_min: np.ndarray,
                 theta_max: np.ndarray, *, rate: float, steps: int, ideal_sensing: bool,
                 adapting: bool | None = None, scratch_dir: str | Path | None = None) -> None:
        self.robot, self.names, self.rate, self.steps = robot, tuple(parameter_names), rate, steps
        self.theta_min, self.theta_max = np.asarray(theta_min, float), np.asarray(theta_max, float)
        self.ideal_sensing, self._promised_constant = ideal_sensing, adapting is False
        self._dir = scratch_dir
        self.n = 0
        self._t: list[float] = []  # the first two times
        self._t_end = 0.0
        self._tables: list[ScratchTable] = []
        self._streams: dict[str, _ErrorStream] = {}
        self._measured_true = True
        self._data: pin.Data | None = None
        #: the compiled batch FK of the error rows (measured sensing only; None: the Python rows)
        self._kinematics = None if ideal_sensing else native.kinematics(robot.model, robot.ee_frame_id)
        self._torque: ScratchTable | None = None
        self._tau2_sum: np.ndarray | None = None
        self._steps: ScratchTable | None = None  # |τ_k+1 − τ_k|², one row fewer than the steps
        self._tau_last: np.ndarray | None = None  # the last τ row added: the next window's first step starts there
        self._saturated = 0
        p = len(self.names)
        self._hat0: np.ndarray | None = None
        self._constant = True
        self._hat_last, self._true_last = np.zeros(p), np.zeros(p)
        self._rel: ScratchTable | None = None
        self._on = np.zeros(p, dtype=np.int64)
        self._settle = SettleTracker(self.names)

    # -- feeding -------------------------------------------------------------------------------------

    def add(self, trace: Trace, window: InputWindow, rows: int) -> None:
        """Steps ``trace.k0 … trace.k0 + rows − 1`` (``window``: the inputs of the same steps). Steps
        already added are skipped, so the same window may be handed again as it fills."""
        if window.k0 != trace.k0:
            raise ValueError(f"the trace window starts at step {trace.k0}, its inputs at step {window.k0}")
        if trace.k0 > self.n:
            raise ValueError(f"steps {self.n} … {trace.k0 - 1} were never added (windows must be contiguous)")
        if trace.k0 + rows > self.steps:
            raise ValueError(f"step {trace.k0 + rows - 1} is past the run's {self.steps} steps")
        a, b = self.n - trace.k0, rows
        if a >= b:
            return
        saved = self._save()
        try:
            self._add(trace, window, a, b)
        except BaseException:  # Ctrl-C included: as if this call never happened, so it may be made again
            self._restore(saved)
            raise

    def _save(self) -> list[tuple[object, dict[str, object]]]:
        objects: list[object] = [self, self._settle, *self._streams.values(), *self._tables]
        return [(o, {k: v.copy() if isinstance(v, np.ndarray | dict | list) else v for k, v in vars(o).items()})
                for o in objects]

    @staticmethod
    def _restore(saved: list[tuple[object, dict[str, object]]]) -> None:
        for o, state in saved:
            vars(o).update(state)

    def _add(self, trace: Trace, window: InputWindow, a: int, b: int) -> None:
        t = trace.t[a:b]
        if len(self._t) < 2:
            self._t.extend(float(x) for x in t[: 2 - len(self._t)])
        self._t_end = float(t[-1])
        self._add_errors(trace, window, a, b)
        if self._torque is None:
            self._torque = self._table(1)
        t2, tau2 = torque_rows(trace.tau[a:b])
        self._torque.append(t2[:, None])
        self._tau2_sum = _continue_sum(self._tau2_sum, tau2)
        self._add_torque_steps(trace.tau[a:b])
        self._saturated += int(np.count_nonzero(trace.saturated[a:b]))
        if self.names:
            self._add_parameters(trace.t[a:b], trace.theta_hat[a:b], trace.theta_true[a:b])
        self.n += b - a

    def _add_torque_steps(self, tau: np.ndarray) -> None:
        """The torque-rate terms of these rows, the step from the previous window's last row included."""
        if self._steps is None:
            self._steps = self._table(1)
        rows = tau if self._tau_last is None else np.vstack([self._tau_last[None, :], tau])
        if len(rows) > 1:
            self._steps.append(torque_step_rows(rows)[:, None])
        self._tau_last = tau[-1].copy()

    def _table(self, width: int) -> ScratchTable:
        table = ScratchTable(width, self._dir)
        self._tables.append(table)
        return table

    def _add_errors(self, trace: Trace, window: InputWindow, a: int, b: int) -> None:
        if self._measured_true and not sensing_is_ideal(trace.q[a:b], trace.q_meas[a:b], trace.v[a:b],
                                                         trace.v_meas[a:b]):
            if self.ideal_sensing:
                raise ValueError(f"ideal_sensing, but the measured state differs from the true one in steps "
                                 f"{trace.k0 + a} … {trace.k0 + b - 1}")
            self._measured_true = False
            self._streams.pop("controller", None)  # its table stays open until close(): this call may be undone
        if self._measured_true:
            self._stream("controller").add(trace.e[a:b])
        if not self.ideal_sensing:
            if self._data is None:
                self._data = self.robot.model.createData()
            desired = desired_rows(window.desired, a, b)
            if desired.steps != b - a:
                raise ValueError(f"the inputs hold steps {window.k0} … {window.k1 - 1}, not up to step "
                                 f"{trace.k0 + b - 1}")
            e, _ = fk_errors(self.robot, trace.q[a:b], trace.v[a:b], desired, self._data, rates=False,
                             kinematics=self._kinematics)
            self._stream("fk").add(e)

    def _stream(self, source: str) -> _ErrorStream:
        if source not in self._streams:
            self._streams[source] = _ErrorStream(self._dir)
            self._tables.append(self._streams[source].table)
        return self._streams[source]

    def _add_parameters(self, t: np.ndarray, hat: np.ndarray, true: np.ndarray) -> None:
        if self._hat0 is None:
            self._hat0 = hat[0].copy()
        if self._constant and not np.all(hat == self._hat0):
            if self._promised_constant:
                raise ValueError("adapting=False, but θ̂ changed during the run")
            self._constant = False
        self._hat_last, self._true_last = hat[-1].copy(), true[-1].copy()
        if self._promised_constant:
            return
        rel = relative_parameter_errors(hat, true, self.theta_min, self.theta_max)
        if self._rel is None:
            self._rel = self._table(len(self.names))
        self._rel.append(rel)
        self._on += np.count_nonzero(on_bound(hat, self.theta_min, self.theta_max), axis=0)
        self._settle.add(t, rel)

    # -- the result ----------------------------------------------------------------------------------

    def result(self) -> Metrics:
        """The metrics of the steps added so far (the scratch file stays: more steps may follow)."""
        n = self.n
        if n == 0:
            return metrics_from_totals(Totals.of(np.zeros((0, 6)), np.zeros((0, 6)), np.zeros(0, dtype=bool)),
                                       np.zeros(0), (), 0.0)
        stream = self._streams["controller" if self._measured_true else "fk"]
        assert self._torque is not None and self._tau2_sum is not None and stream.pos2_sum is not None
        p2, r2 = pairwise_sum(stream.table, 0, n)
        totals = Totals(n, p2, r2, pairwise_sum(self._torque, 0, n)[0], stream.pos2_sum, self._tau2_sum,
                        stream.norm_max, stream.rot_max, stream.abs_pos_max, stream.norm_final,
                        stream.abs_pos_final, self._saturated,
                        pairwise_sum(self._steps, 0, n - 1)[0] if n > 1 and self._steps is not None else float("nan"),
                        self._t[1] - self._t[0] if n > 1 else float("nan"))
        theta_err, theta_rel = final_parameter_errors(self._hat_last, self._true_last, self.theta_min,
                                                      self.theta_max)
        return metrics_from_totals(totals, theta_err, self.names, run_duration(n, np.array(self._t)), theta_rel,
                                   self._convergence())

    def _convergence(self) -> dict[str, dict[str, float | None]]:
        """As metrics.convergence_metrics on the whole arrays, for a θ̂ that adapted."""
        n = self.n
        if not self.names or self._constant:
            return {}
        assert self._rel is not None
        first = last_quarter_start(n)
        return convergence_from(self._settle.times(), _column_sum(self._rel, first, n) / (n - first), self._on / n,
                                self.names)

    # -- resources -----------------------------------------------------------------------------------

    @property
    def scratch_bytes(self) -> int:
        """Bytes in the scratch file(s) so far."""
        return sum(table.bytes for table in self._tables)

    @property
    def scratch_bytes_per_step(self) -> int:
        """What the scratch file grows by per step (for a disk-space check before the run): |e_p|², |e_r|²,
        |τ|² and |Δτ|², the relative θ errors unless ``adapting=False`` (with measured sensing, 16 more while
        every measured row has equalled the true one: the controller's e is kept too, normally for
        the first window only)."""
        return 8 * (4 + (0 if self._promised_constant else len(self.names)))

    def close(self) -> None:
        """Release the scratch file (idempotent)."""
        for table in self._tables:
            table.close()

    def __enter__(self) -> MetricsAccumulator:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
