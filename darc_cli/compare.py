"""Compare runs (DESIGN.md §5, last stage): metrics side by side, config diff, signal diff.

Like Simulink's Data Inspector, in a terminal. The first run is the baseline.

Signal diff: signals are paired by name; each is compared column by column with
tolerance ``max(abstol, reltol·|baseline|)`` (``exact``: zero). Time alignment:
when both runs sample the same instants (every common time within ``timetol``)
rows are compared one to one over the common length — the overlap; otherwise
the other run is linearly interpolated onto the baseline's time stamps inside
the overlap ``[max t₀, min t_end]``. A signal is *unaligned* when it exists in
one run only, has another width (e.g. another parameter set), or the runs do
not overlap in time.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.export import column_names
from darc_cli.recorders.rundata import RunData

__all__ = [
    "LoadedRun",
    "SignalDiff",
    "SignalReport",
    "config_diff",
    "flat_metrics",
    "load_run",
    "plot_runs",
    "salvage_note",
    "signal_diff",
]


@dataclass
class LoadedRun:
    folder: Path
    data: RunData
    summary: dict[str, Any]

    @property
    def run_id(self) -> str:
        return self.folder.name


def load_run(ref: str, root: Path | None = None, *, salvage: bool = False) -> LoadedRun:
    """A run by id, unique id prefix or folder path, read from its MCAP (the source of truth).

    ``salvage`` keeps what a damaged MCAP holds before the damage instead of refusing it; recovering
    no step at all is refused (there is nothing to replay, export or compare).
    """
    import json

    from darc_cli.recorders.mcap import read_mcap
    from darc_cli.runs import SUMMARY, find_run

    folder = find_run(ref, root)
    mcap = folder / "run.mcap"
    if not mcap.exists():
        raise DarcError(f"run {folder.name} has no run.mcap", "it was recorded with --no-mcap; re-run it")
    data = read_mcap(mcap, salvage=salvage)
    if not data.complete and data.steps == 0:
        raise DarcError(f"--salvage recovered 0 steps from {mcap}: {data.problem}",
                        "nothing before the damage holds a step; re-run the simulation")
    try:
        summary = json.loads((folder / SUMMARY).read_text())
    except (OSError, ValueError):
        summary = dict(data.summary)
    return LoadedRun(folder, data, summary)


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
        if name == "parameter_error_norm" and not metrics.get("parameter_error"):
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
    flats = [_flatten(tomllib.loads(text)) for text in configs]
    for flat, extra in zip(flats, recording or [{}] * len(flats), strict=True):
        flat |= {f"record.{k}": v for k, v in extra.items()}
    keys = sorted(set().union(*flats))
    return {k: [f.get(k) for f in flats] for k in keys if len({repr(f.get(k)) for f in flats}) > 1}


@dataclass
class SignalDiff:
    name: str
    status: str  # "within" | "out" | "unaligned"
    max_abs: float = 0.0
    worst_column: str = ""
    worst_time: float = float("nan")
    out_count: int = 0  # samples out of tolerance
    note: str = ""


@dataclass
class SignalReport:
    baseline: str
    other: str
    alignment: str
    overlap: tuple[float, float]
    compared_rows: int
    signals: list[SignalDiff] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(s.status == status for s in self.signals)

    @property
    def ok(self) -> bool:
        return self.count("out") == 0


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
    mode, rows_a, rows_b, t_query = _aligned(a, b, timetol)
    ta = np.asarray(a.arrays["t"])
    overlap = (float(ta[rows_a[0]]), float(ta[rows_a[-1]])) if rows_a.size else (float("nan"), float("nan"))
    report = SignalReport(names[0], names[1], mode, overlap, int(rows_a.size))
    tb = np.asarray(b.arrays["t"])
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
        diff = np.abs(x - y)
        tol = np.maximum(abstol, reltol * np.abs(x))
        bad = diff > tol
        finite = np.where(np.isnan(diff), np.inf, diff)
        i, j = np.unravel_index(int(np.argmax(finite)), finite.shape)
        columns = column_names(name, va.shape[1], a)
        report.signals.append(
            SignalDiff(
                name,
                "out" if bad.any() else "within",
                max_abs=float(finite[i, j]),
                worst_column=columns[j],
                worst_time=float(ta[rows_a[i]]),
                out_count=int(bad.sum()),
            )
        )
    return report


def plot_runs(runs: list[LoadedRun], path: Path) -> Path:
    """Overlay position/orientation error norms and parameter estimates of every run (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with_theta = [r for r in runs if r.data.parameter_names]
    fig = Figure(figsize=(11, 8 if with_theta else 5.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3 if with_theta else 2, 1, sharex=True)
    for i, run in enumerate(runs, 1):
        d = run.data.arrays
        t, e = np.asarray(d["t"]), np.asarray(d["e"])
        axes[0].plot(t, np.linalg.norm(e[:, :3], axis=1) * 1e3, label=f"[{i}] {run.run_id}", lw=1)
        axes[1].plot(t, np.linalg.norm(e[:, 3:], axis=1) * 1e3, lw=1)
    axes[0].set_ylabel("‖e_p‖ [mm]")
    axes[1].set_ylabel("‖e_R‖ [mrad]")
    axes[0].legend(fontsize=7, loc="upper right")
    if with_theta:
        ax = axes[2]
        for k, run in enumerate(runs, 1):
            if not run.data.parameter_names:
                continue
            names = list(run.data.parameter_names)
            th, tt = np.asarray(run.data.arrays["theta_hat"]), np.asarray(run.data.arrays["theta_true"])
            t = np.asarray(run.data.arrays["t"])
            first = ("payload.m", "payload.mc_x", "payload.mc_y", "payload.mc_z")
            picks = [names.index(n) for n in first if n in names]
            for i in picks or range(min(4, len(names))):
                (line,) = ax.plot(t, th[:, i], lw=1, label=f"{names[i]} · [{k}]")
                ax.plot(t, tt[:, i], lw=0.8, ls="--", color=line.get_color())
        ax.set_ylabel("θ̂ (solid) vs θ (dashed)")
        ax.legend(fontsize=6, loc="upper right", ncol=2)
    axes[-1].set_xlabel("sim time [s]")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
