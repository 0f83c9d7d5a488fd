"""Compare runs (docs/design.md §5, last stage): metrics side by side, config diff, signal diff.

Like Simulink's Data Inspector, in a terminal. The first run is the baseline.

Signal diff: signals are paired by name; each is compared column by column with
tolerance ``max(abstol, reltol·|baseline|)`` (``exact``: zero). Time alignment:
when both runs sample the same instants (every common time within ``timetol``)
rows are compared one to one over the common length — the overlap; otherwise
the other run is linearly interpolated onto the baseline's time stamps inside
the overlap ``[max t₀, min t_end]``. A signal is *unaligned* when it exists in
one run only, has another width (e.g. another parameter set), or the runs do
not overlap in time. Recorded steps of one run that the other lacks (a run cut
short, salvaged, or longer) are a difference too: each signal within tolerance
over the common steps is then *partial*, and the report counts the steps in each
run only. As a check (``darc compare --check``) a comparison passes only when
every signal was compared over every step of both runs and is within: an
unaligned or partial signal, or nothing compared at all, fails it.

Units of every number come from the signal's name (:func:`unit_of`): joint
signals in rad, rad/s, N·m; task-space ones in m and rad (x, y, z / rx, ry, rz
columns), their rates and wrenches likewise; θ per parameter (kg, kg·m, kg·m²,
N·m·s/rad, N·m). Parameter errors are compared relative to each parameter
(:func:`parameter_errors`), since a norm across kg and N·m means nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.export import column_names
from darc_cli.recorders.rundata import RunData
from darc_cli.run_summary import parameter_unit
from darc_cli.schema import parse_toml

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "Comparison",
    "LoadedRun",
    "ParameterError",
    "SignalDiff",
    "SignalReport",
    "check_tolerances",
    "check_verdict",
    "compare_runs",
    "comparison_json",
    "config_diff",
    "flat_metrics",
    "load_run",
    "metric_rows",
    "metric_unit",
    "overlay_figure",
    "parameter_errors",
    "parameter_unit",
    "plot_runs",
    "salvage_note",
    "salvage_used",
    "settings",
    "signal_diff",
    "unit_of",
]


@dataclass
class LoadedRun:
    folder: Path
    data: RunData
    summary: dict[str, Any]
    note: str | None = None  # something to tell the user about the run (it died: what was read)

    @property
    def run_id(self) -> str:
        return self.folder.name


def load_run(ref: str, root: Path | None = None, *, salvage: bool = False) -> LoadedRun:
    """A run by id, unique id prefix or folder path, read from its MCAP (the source of truth).

    ``salvage`` keeps what a damaged MCAP holds before the damage instead of refusing it; recovering
    no step at all is refused (there is nothing to replay, export or compare). A run whose
    process died (summary.json still says ``running``, the process is gone) is read as salvaged:
    its summary then says ``died`` and ``note`` how far it got. A summary.json that is not a darc
    summary is a :class:`DarcError` naming it; a missing one is replaced by the MCAP's copy.
    """
    from darc_cli.recorders.mcap_reader import read_mcap
    from darc_cli.runs import SUMMARY, find_run, read_summary, run_state

    folder = find_run(ref, root)
    mcap = folder / "run.mcap"
    path = folder / SUMMARY
    stored = read_summary(path) if path.exists() or path.is_symlink() else None
    state = run_state(stored, path) if stored is not None else None
    if not mcap.exists():
        if state in ("running", "died"):
            raise DarcError(f"run {folder.name} is {state} and has no run.mcap yet",
                            "nothing of it was recorded; re-run it" if state == "died" else "wait until it ends")
        raise DarcError(f"run {folder.name} has no run.mcap", "it was recorded with --no-mcap; re-run it")
    if state == "running" and not salvage:
        try:
            data = read_mcap(mcap)
        except DarcError:
            proc = _process_of(stored)
            raise DarcError(f"run {folder.name} is still running (process {proc.get('pid', '?')} on "
                            f"{proc.get('host', '?')})", "wait until it ends, or read what it wrote so far "
                            "with --salvage") from None
    else:
        try:
            data = read_mcap(mcap, salvage=salvage or state == "died")
        except DarcError as err:
            if state != "died":
                raise
            raise DarcError(f"run {folder.name} died before its run.mcap held a step it can vouch for ({err})",
                            "nothing of it was recorded; re-run it") from None
    if not data.complete and data.steps == 0:
        if state == "died":
            raise DarcError(f"run {folder.name} died before its run.mcap held a step ({data.problem})",
                            "nothing of it was recorded; re-run it")
        raise DarcError(f"--salvage recovered 0 steps from {mcap}: {data.problem}",
                        "nothing before the damage holds a step; re-run the simulation")
    if stored is None:  # the MCAP's copy, if it is a summary (a damaged file may hold anything)
        from darc_cli.runs import summary_problem

        stored = dict(data.summary) if summary_problem(data.summary) is None else {}
    summary, note = _checked(folder, stored, data) if state in ("complete", "incomplete") else (stored, None)
    if state == "died":
        t_end = float(data.arrays["t"][-1]) if data.steps else 0.0
        proc = _process_of(summary)
        summary = summary | {"status": "died", "stop_reason": f"died at t ≈ {t_end:.3f} s", "steps": data.steps}
        note = (f"run {folder.name} died at t ≈ {t_end:.3f} s (its process {proc.get('pid', '?')} on "
                f"{proc.get('host', '?')} is gone); read {data.steps} steps from its run.mcap")
    return LoadedRun(folder, data, summary, note)


def _checked(folder: Path, stored: dict[str, Any], data: RunData) -> tuple[dict[str, Any], str | None]:
    """summary.json held against run.mcap's CRC-checked copy of it (a whole read only: a salvage's copy is
    dropped) and the files it lists: the summary to show (the copy where they differ) and what is wrong."""
    from darc_cli.runs import checked_summary, missing_files

    notes = missing_files(folder, stored)
    summary = stored
    if data.complete and data.summary:
        if data.summary.get("run_id") != stored.get("run_id"):
            raise DarcError(f"run {folder.name}: its run.mcap is the recording of run {data.summary.get('run_id')}, "
                            f"not of {stored.get('run_id')} (summary.json)",
                            "put the run's own run.mcap back, or read the other run's folder")
        summary, diffs = checked_summary(stored, data.summary)
        if diffs:
            more = f"; and {len(diffs) - 3} more" if len(diffs) > 3 else ""
            notes.insert(0, f"{folder / 'summary.json'} differs from run.mcap's checked copy "
                            f"({'; '.join(diffs[:3])}{more}); shown: run.mcap's")
    return summary, (f"run {folder.name}: " + "; ".join(notes)) if notes else None


def _process_of(summary: dict[str, Any] | None) -> dict[str, Any]:
    proc = (summary or {}).get("process")
    return proc if isinstance(proc, dict) else {}


def salvage_used(salvage: bool, loaded: list[LoadedRun]) -> None:
    """``--salvage`` on recordings that are all whole does nothing: say so (one warning line) rather than
    let the flag pass unnoticed; the command goes on, so a script may pass it to every run."""
    if salvage and all(run.data.complete for run in loaded):
        import warnings

        names = ", ".join(run.run_id for run in loaded)
        warnings.warn(f"--salvage: the run.mcap of {names} is whole, there was nothing to salvage", stacklevel=2)


def salvage_note(run: LoadedRun) -> str | None:
    """What a salvaged read recovered, e.g. ``salvaged: 734 of 1000 steps, up to t = 0.733 s (truncated: …)``;
    ``None`` for a whole recording. The total is the run's own count (summary.json or the MCAP's), in
    recorded rows (every ``decimate``-th control step)."""
    data = run.data
    if data.complete:
        return None
    steps = run.summary.get("steps", data.summary.get("steps")) if isinstance(run.summary, dict) else None
    total = -(-steps // data.decimate) if isinstance(steps, int) and not isinstance(steps, bool) else None
    of = f" of {total}" if total is not None and total >= data.steps else ""
    end = float(data.arrays["t"][-1]) if data.steps else 0.0
    return f"salvaged: {data.steps}{of} steps, up to t = {end:.3f} s ({data.problem})"


def flat_metrics(summary: dict[str, Any]) -> dict[str, float]:
    """The §6 metrics of a summary as ``name → value``, per-axis and per-parameter entries spread out."""
    metrics = summary.get("metrics") or {}
    out: dict[str, float] = {}
    for name, value in metrics.items():
        if name in ("parameter_error_norm", "parameter_error_relative_norm") and not metrics.get("parameter_error"):
            continue  # a controller without estimates has no parameter error, not a zero one
        if isinstance(value, dict):
            # None (a parameter that never settled) reads as NaN: not a number, not a zero
            out |= {f"{name}[{k}]": float("nan") if v is None else float(v) for k, v in value.items()}
        elif isinstance(value, list | tuple):
            labels = ("x", "y", "z") if len(value) == 3 else [str(i + 1) for i in range(len(value))]
            out |= {f"{name}[{lab}]": float(v) for lab, v in zip(labels, value, strict=True)}
        else:
            out[name] = float(value)
    return out


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out |= _flatten(value, name + ".")
        else:
            out[name] = value
    return out


def config_diff(configs: list[str], recording: list[dict[str, Any]] | None = None) -> dict[str, list[Any]]:
    """Keys (dotted) whose values differ between the resolved configs, with each run's value (None: absent).

    ``recording`` adds how each run was recorded (``record.decimate``): not part of the
    simulation's config, but it changes the recorded signals.
    """
    flats = [_flatten(parse_toml(text, "a run's config")) for text in configs]
    for flat, extra in zip(flats, recording or [{}] * len(flats), strict=True):
        flat |= {f"record.{k}": v for k, v in extra.items()}
    keys = sorted(set().union(*flats))
    return {k: [f.get(k) for f in flats] for k in keys if len({repr(f.get(k)) for f in flats}) > 1}


def check_tolerances(abstol: float, reltol: float, timetol: float) -> None:
    """Tolerances are finite and ≥ 0: a NaN compares false with everything and would pass any difference."""
    for flag, value in (("--abstol", abstol), ("--reltol", reltol), ("--timetol", timetol)):
        if not math.isfinite(value) or value < 0:
            raise DarcError(f"{flag} must be a finite number ≥ 0 (got {value:g})", f"pass e.g. {flag} 1e-9")


# Units of the signals (SI, as recorded): joint signals one unit for every column; task-space
# six-vectors (x, y, z, rx, ry, rz) a translational and a rotational unit.
_JOINT_UNITS = {"q": "rad", "q_meas": "rad", "v": "rad/s", "v_meas": "rad/s", "tau": "N·m", "tau_cmd": "N·m"}
_TASK_UNITS = {
    "e": ("m", "rad"), "e_dot": ("m/s", "rad/s"), "s": ("m/s", "rad/s"), "xd_dot": ("m/s", "rad/s"),
    "F": ("N", "N·m"), "F_a": ("N", "N·m"), "F_s1": ("N", "N·m"), "F_s2": ("N", "N·m"), "d": ("N", "N·m"),
}
_OTHER_UNITS = {"p": "m", "p_d": "m", "t": "s", "R": "", "R_d": "", "saturated": ""}


def unit_of(signal: str, column: str, run: RunData | None = None) -> str:
    """The unit of one column (as named by :func:`~darc_cli.export.column_names`) of a recorded signal."""
    label = column.removeprefix(f"{signal}.") if column != signal else ""
    if signal in _JOINT_UNITS:
        return _JOINT_UNITS[signal]
    if signal in _TASK_UNITS:
        linear, angular = _TASK_UNITS[signal]
        return angular if label.startswith("r") else linear
    if signal in ("theta_hat", "theta_true"):
        return parameter_unit(label)
    return _OTHER_UNITS.get(signal, "")


def metric_unit(name: str) -> str:
    """The unit of a flat metric (:func:`flat_metrics`), e.g. ``position_rms_axis_mm[x]`` → mm."""
    if name.endswith("_mm") or "_mm[" in name:
        return "mm"
    if "_mrad" in name:
        return "mrad"
    if name.startswith("torque_rms"):
        return "N·m"
    if name.startswith("parameter_error_relative"):
        return "relative"
    if name.startswith("parameter_error["):
        return parameter_unit(name[len("parameter_error["):-1])
    if name == "duration":
        return "s"
    if name == "saturation_fraction":
        return "fraction"
    return ""


def _with_unit(value: float, unit: str) -> str:
    return f"{value:.3g} {unit}".rstrip()


@dataclass
class SignalDiff:
    name: str
    status: str  # "within" | "out" | "unaligned" | "partial" (within over the common steps; some in one run only)
    max_abs: float = 0.0
    worst_column: str = ""
    worst_time: float = float("nan")
    out_count: int = 0  # samples (row × column) out of tolerance
    note: str = ""
    samples: int = 0  # samples (row × column) compared
    unit: str = ""  # of max_abs: the worst column's
    columns: int = 0
    rows_only: int = 0  # recorded steps of this signal in one run only (not compared)

    def describe(self) -> str:
        """One line: the largest difference with its unit, where and when, and how many samples were out."""
        if self.status == "unaligned":
            return self.note
        text = (f"max |Δ| {_with_unit(self.max_abs, self.unit)} at {self.worst_column}, t = {self.worst_time:.3f} s; "
                f"{self.out_count} of {self.samples} samples out "
                f"({self.samples // max(self.columns, 1)} rows × {self.columns} columns)")
        return f"{text}; {self.note}" if self.note else text


@dataclass
class SignalReport:
    baseline: str
    other: str
    alignment: str
    overlap: tuple[float, float]
    compared_rows: int
    signals: list[SignalDiff] = field(default_factory=list)
    #: run name → its recorded steps the other run has no counterpart of (outside the common ones)
    rows_only: dict[str, int] = field(default_factory=dict)

    def count(self, status: str) -> int:
        return sum(s.status == status for s in self.signals)

    def only_text(self) -> str:
        """``1000 steps in B only``: the recorded steps of one run that were not compared ('' if none)."""
        return ", ".join(f"{n} recorded steps in {name} only" for name, n in self.rows_only.items() if n)

    @property
    def ok(self) -> bool:
        """Passes a check: something was compared, every signal over every step of both runs, and is within."""
        return (self.count("within") > 0 and self.count("out") == 0 and self.count("unaligned") == 0
                and self.count("partial") == 0 and not any(self.rows_only.values()))


def _aligned(a: RunData, b: RunData, timetol: float) -> tuple[str, np.ndarray, np.ndarray | None, np.ndarray]:
    """How to pair rows: ``(mode, rows_a, rows_b or None, weights)``; see the module docstring."""
    ta, tb = np.asarray(a.arrays["t"]), np.asarray(b.arrays["t"])
    n = min(ta.size, tb.size)
    if n and np.all(np.abs(ta[:n] - tb[:n]) <= timetol):
        return "index", np.arange(n), np.arange(n), np.zeros(0)
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    rows = np.flatnonzero((ta >= lo - timetol) & (ta <= hi + timetol))
    return "interpolated", rows, None, np.clip(ta[rows], tb[0], tb[-1])


def signal_diff(
    a: RunData, b: RunData, *, abstol: float = 0.0, reltol: float = 0.0, timetol: float = 1e-9,
    names: tuple[str, str] = ("A", "B"),
) -> SignalReport:
    """Compare every signal of ``b`` against the baseline ``a``."""
    check_tolerances(abstol, reltol, timetol)
    for run, name in ((a, names[0]), (b, names[1])):
        if run.steps == 0:
            raise DarcError(f"run {name} has no recorded steps: there is nothing to compare",
                            "compare runs that recorded at least one step (see `darc runs`)")
    mode, rows_a, rows_b, t_query = _aligned(a, b, timetol)
    ta = np.asarray(a.arrays["t"])
    overlap = (float(ta[rows_a[0]]), float(ta[rows_a[-1]])) if rows_a.size else (float("nan"), float("nan"))
    tb = np.asarray(b.arrays["t"])
    only = {names[0]: int(ta.size - rows_a.size), names[1]: _rows_only_b(ta, tb, mode, rows_a.size, timetol)}
    report = SignalReport(names[0], names[1], mode, overlap, int(rows_a.size), rows_only=only)
    partial = report.only_text()
    for name in sorted(set(a.arrays) | set(b.arrays)):
        if name == "t":
            continue
        if name not in a.arrays or name not in b.arrays:
            missing = names[1] if name in a.arrays else names[0]
            report.signals.append(SignalDiff(name, "unaligned", note=f"not in {missing}"))
            continue
        va = np.asarray(a.arrays[name], dtype=float).reshape(ta.size, -1)
        vb = np.asarray(b.arrays[name], dtype=float).reshape(tb.size, -1)
        if va.shape[1] != vb.shape[1] or (name.startswith("theta") and a.parameter_names != b.parameter_names):
            report.signals.append(SignalDiff(name, "unaligned", note="different columns (e.g. parameter sets)"))
            continue
        if rows_a.size == 0:
            report.signals.append(SignalDiff(name, "unaligned", note="the runs do not overlap in time"))
            continue
        if va.shape[1] == 0:  # e.g. θ̂ of a controller that adapts nothing: nothing to compare
            continue
        x = va[rows_a]
        if rows_b is not None:
            y = vb[rows_b]
        else:
            y = np.column_stack([np.interp(t_query, tb, vb[:, j]) for j in range(vb.shape[1])])
        with np.errstate(invalid="ignore"):  # ∞ − ∞, 0 × ∞: an infinity is judged below, not by its tolerance
            diff = np.abs(x - y)
            tol = np.maximum(abstol, reltol * np.abs(x))
        # the same value (a NaN or an infinity in both, say: a run that diverged alike) is no difference; a NaN
        # or an infinity in one run only is one, however large the tolerance
        same = (x == y) | (np.isnan(x) & np.isnan(y))
        bad = ~same & ~(diff <= tol)
        finite = np.where(same, 0.0, np.where(np.isnan(diff), np.inf, diff))
        i, j = np.unravel_index(int(np.argmax(finite)), finite.shape)
        columns = column_names(name, va.shape[1], a)
        report.signals.append(
            SignalDiff(
                name,
                "out" if bad.any() else "partial" if partial else "within",
                max_abs=float(finite[i, j]),
                worst_column=columns[j],
                worst_time=float(ta[rows_a[i]]),
                out_count=int(bad.sum()),
                samples=int(bad.size),
                columns=int(bad.shape[1]),
                unit=unit_of(name, columns[j], a),
                rows_only=sum(only.values()),
                note=f"not compared: {partial}" if partial else "",
            )
        )
    return report


def _rows_only_b(ta: np.ndarray, tb: np.ndarray, mode: str, common: int, timetol: float) -> int:
    """Recorded steps of the other run that nothing was compared with: past the common length (paired one to
    one), or outside the baseline's time span (interpolated)."""
    if mode == "index":
        return int(tb.size - common)
    if common == 0:
        return int(tb.size)
    return int(np.count_nonzero((tb < ta[0] - timetol) | (tb > ta[-1] + timetol)))


@dataclass(frozen=True)
class ParameterError:
    """One θ entry at the end of a run: estimate, truth, their difference in its unit and relative to it."""

    name: str
    unit: str
    estimate: float
    true: float
    absolute: float  # |θ̂ᵢ − θᵢ|, in ``unit``
    relative: float  # |θ̂ᵢ − θᵢ| / |θᵢ|, or over the bound width where θᵢ ≈ 0 (metrics.relative_parameter_errors)


def parameter_errors(run: RunData) -> list[ParameterError]:
    """The parameter errors at a run's last recorded row (none for a controller that estimates nothing)."""
    from darc_cli.metrics import relative_parameter_errors

    if not run.parameter_names or run.steps == 0:
        return []
    th, tt = np.asarray(run.arrays["theta_hat"])[-1], np.asarray(run.arrays["theta_true"])[-1]
    rel = relative_parameter_errors(th, tt, run.theta_min, run.theta_max)
    return [ParameterError(n, parameter_unit(n), float(th[i]), float(tt[i]), float(abs(th[i] - tt[i])), float(rel[i]))
            for i, n in enumerate(run.parameter_names)]


def _adapts(run: LoadedRun) -> bool:
    """θ̂ moved during the run: a controller that does not adapt records a flat, uninformative θ̂."""
    if not run.data.parameter_names or run.data.steps == 0:
        return False
    th = np.asarray(run.data.arrays["theta_hat"])
    return bool(np.any(th != th[:1]))


def plot_runs(runs: list[LoadedRun], path: Path) -> Path:
    """:func:`overlay_figure` of the runs as a PNG, written atomically (a failure leaves ``path`` as it was)."""
    from darc_cli.outputs import atomic_write

    fig = overlay_figure(runs)
    with atomic_write(path) as (tmp,):
        fig.savefig(tmp, dpi=110, format="png")
    return path


def overlay_figure(runs: list[LoadedRun]) -> Figure:
    """Error norms of every run and, per parameter, θ̂ with θ and its bounds (a Matplotlib figure, Agg).

    Up to four parameters (the payload mass and first moments first) get a panel each:
    θ̂ of every adapting run (solid), the true θ (dotted) and the bounds θ_min, θ_max
    (dashed). A run whose θ̂ never moves (a controller that does not adapt) is left out.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    adapting = [(k, r) for k, r in enumerate(runs, 1) if _adapts(r)]
    names = list(dict.fromkeys(n for _, r in adapting for n in r.data.parameter_names))
    first = ("payload.m", "payload.mc_x", "payload.mc_y", "payload.mc_z")
    picks = [n for n in first if n in names] or names[:4]
    fig = Figure(figsize=(11, 5.5 + 2.2 * len(picks)), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(2 + len(picks), 1, sharex=True))
    for i, run in enumerate(runs, 1):
        d = run.data.arrays
        t, e = np.asarray(d["t"]), np.asarray(d["e"])
        axes[0].plot(t, np.linalg.norm(e[:, :3], axis=1) * 1e3, label=f"[{i}] {run.run_id}", lw=1)
        axes[1].plot(t, np.linalg.norm(e[:, 3:], axis=1) * 1e3, lw=1)
    axes[0].set_ylabel("‖e_p‖ [mm]")
    axes[1].set_ylabel("‖e_R‖ [mrad]")
    axes[0].legend(fontsize=7, loc="upper right")
    for ax, name in zip(axes[2:], picks, strict=True):
        for k, run in adapting:
            if name not in run.data.parameter_names:
                continue
            j = run.data.parameter_names.index(name)
            t = np.asarray(run.data.arrays["t"])
            (line,) = ax.plot(t, np.asarray(run.data.arrays["theta_hat"])[:, j], lw=1, label=f"θ̂ [{k}]")
            ax.plot(t, np.asarray(run.data.arrays["theta_true"])[:, j], lw=1, ls=":", color=line.get_color(),
                    label=f"θ [{k}]")
            for bound, label in ((run.data.theta_min, "θ_min"), (run.data.theta_max, "θ_max")):
                if j < np.size(bound) and np.isfinite(bound[j]):
                    ax.axhline(float(bound[j]), lw=0.8, ls="--", color=line.get_color(), alpha=0.6,
                               label=f"{label} [{k}]")
        unit = parameter_unit(name)
        ax.set_ylabel(f"{name} [{unit}]" if unit else name, fontsize=8)
        ax.legend(fontsize=6, loc="upper right", ncol=3)
    axes[-1].set_xlabel("sim time [s]")
    return fig


def settings(check: bool, exact: bool, abstol: float | None, reltol: float | None,
             timetol: float) -> tuple[bool, float, float]:
    """``(is_check, abstol, reltol)`` from the flags: any tolerance or ``--exact`` makes a comparison a check."""
    is_check = check or exact or abstol is not None or reltol is not None
    if exact and ((abstol or 0.0) != 0.0 or (reltol or 0.0) != 0.0):
        raise DarcError("--exact means zero tolerance", "drop --abstol/--reltol, or drop --exact")
    abstol, reltol = abstol or 0.0, reltol or 0.0
    check_tolerances(abstol, reltol, timetol)
    return is_check, abstol, reltol


@dataclass
class Comparison:
    """Runs compared to the first one: their flat metrics, config diff and one signal report per other run."""

    runs: list[LoadedRun]
    warnings: list[str]
    metrics: list[dict[str, float]]
    names: list[str]  # every metric name of any run, in first-seen order
    config_diff: dict[str, list[Any]]
    reports: list[SignalReport]
    #: plugin controllers of one name whose source differs between runs (:func:`plugin_code_differences`)
    plugin_code: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every signal report passes a check."""
        return all(rep.ok for rep in self.reports)


def compare_runs(loaded: list[LoadedRun], *, abstol: float, reltol: float, timetol: float) -> Comparison:
    """Compare loaded runs with the first: refuses a run without recorded steps (nothing to compare)."""
    for r in loaded:
        if r.data.steps == 0:
            raise DarcError(f"run {r.run_id} has no recorded steps: there is nothing to compare",
                            "compare runs that recorded at least one step (see `darc runs`)")
    base = loaded[0]
    warnings = [r.note for r in loaded if r.note]
    robots = {r.summary.get("robot") for r in loaded}
    if len(robots) > 1:
        warnings.append(f"runs of different robots ({', '.join(sorted(map(str, robots)))}): joint signals are "
                        "not comparable; task-space errors and metrics are")
    metrics = [flat_metrics(r.summary) for r in loaded]
    for m, r in zip(metrics, loaded, strict=True):  # summaries from before relative errors: from the MCAP
        if not any(k.startswith("parameter_error_relative") for k in m):
            errors = parameter_errors(r.data)
            m |= {f"parameter_error_relative[{pe.name}]": pe.relative for pe in errors}
            if errors:
                m["parameter_error_relative_norm"] = float(np.linalg.norm([pe.relative for pe in errors]))
    names = list(dict.fromkeys(k for m in metrics for k in m))
    cdiff = config_diff([r.data.config_toml for r in loaded], [{"decimate": r.data.decimate} for r in loaded])
    reports = [signal_diff(base.data, r.data, abstol=abstol, reltol=reltol, timetol=timetol,
                           names=(base.run_id, r.run_id)) for r in loaded[1:]]
    plugins = [(parse_toml(r.data.config_toml, "a run's config").get("controller") or {}).get("plugin")
               for r in loaded]
    return Comparison(loaded, warnings, metrics, names, cdiff, reports, plugin_code_differences(plugins))


def plugin_code_differences(plugins: list[dict[str, Any] | None]) -> list[dict[str, Any]]:
    """A plugin controller named alike in several runs whose source hash differs: the runs ran different code.

    ``plugins``: each run's ``controller.plugin`` record (None for a built-in). One entry per such
    controller: its name, each run's hash (None where another controller ran) and the line to print.
    """
    out = []
    for name in dict.fromkeys(p["name"] for p in plugins if p):
        hashes = [p.get("source_sha256") if p and p["name"] == name else None for p in plugins]
        seen = list(dict.fromkeys(h for h in hashes if h is not None))
        if len(seen) > 1:
            out.append({"controller": name, "source_sha256": hashes,
                        "message": f"runs used different code of controller '{name}' (source "
                                   f"{' vs '.join(h[:8] + '…' for h in seen)})"})
    return out


def comparison_json(comp: Comparison, *, check: bool, abstol: float, reltol: float) -> dict[str, Any]:
    """``darc compare --json``: the comparison as plain data."""
    return {
        "runs": [r.run_id for r in comp.runs],
        "warnings": comp.warnings,
        "metrics": {n: [m.get(n) for m in comp.metrics] for n in comp.names},
        "units": {n: metric_unit(n) for n in comp.names},
        "config_diff": comp.config_diff,
        "plugin_code": comp.plugin_code,
        "signal_diff": [
            {"baseline": rep.baseline, "other": rep.other, "alignment": rep.alignment, "overlap": rep.overlap,
             "rows": rep.compared_rows, "within": rep.count("within"), "out": rep.count("out"),
             "unaligned": rep.count("unaligned"), "partial": rep.count("partial"), "rows_only": rep.rows_only,
             "signals": [vars(sig) for sig in rep.signals]}
            for rep in comp.reports
        ],
        "check": check,
        "abstol": abstol,
        "reltol": reltol,
        "ok": comp.ok,
    }


def _number(v: float, spec: str = ".4g") -> str:
    """A metric for a table: counts as integers (14000, not 1.4e+04), the rest to ``spec``."""
    if float(v).is_integer() and abs(v) < 1e15:
        return f"{int(v):{spec[0] if spec[0] in '+-' else ''}d}"
    return f"{v:{spec}}"


def metric_rows(comp: Comparison) -> list[tuple[str, str, list[str]]]:
    """The metrics table: ``(name, unit, cells)``, each run's value with its delta and ratio to the first's."""
    rows = []
    for n in comp.names:
        if n == "parameter_error_norm":  # a norm across kg, kg·m, kg·m², N·m: the relative norm replaces it
            continue
        cells = []
        b = comp.metrics[0].get(n)
        for i, m in enumerate(comp.metrics):
            v = m.get(n)
            if v is None:
                cells.append("—")
            elif i == 0 or b is None:
                cells.append(_number(v))
            else:
                ratio = f" ×{v / b:.3g}" if b not in (0, 0.0) else ""
                cells.append(f"{_number(v)} ({_number(v - b, '+.3g')}{ratio})")
        rows.append((n, metric_unit(n), cells))
    return rows


def check_verdict(comp: Comparison) -> str:
    """Why a check passed or failed, in a few words."""
    reports = comp.reports
    if comp.ok:
        return "every signal within tolerance"
    only = "; ".join(f"[1] vs [{k}]: {rep.only_text()}" for k, rep in enumerate(reports, 2) if rep.only_text())
    if only and all(rep.count("out") + rep.count("unaligned") == 0 for rep in reports):
        return f"steps in one run only ({only})"
    return "some signals are out of tolerance, unaligned or compared over part of a run"
