"""``darc identify RUN``: the offline reference for DARC's estimates (docs/design.md §8).

Batch least squares of the run's parameter set on its recorded plant state and
applied torques (:func:`darc_cli.identification.identify`): the best any estimator
could do on that data, printed beside the truth and DARC's final and last-quarter
estimates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.table import Table

from darc_cli.cli.common import console, user_errors
from darc_cli.errors import DarcError
from darc_cli.outputs import nonempty

# darc's library modules (Pinocchio, the readers and recorders of run folders: 0.3–2 s each to import)
# are imported inside the commands, so `darc --help` starts without them.

__all__ = ["identify_command", "identify_run"]


def identify_run(ref: str, root: Path | None = None, salvage: bool = False) -> dict[str, Any]:
    """Least squares on run ``ref``: names, truth, LS estimate, DARC's final and last-quarter θ̂, fit facts."""
    from darc_cli.compare import load_run, salvage_used
    from darc_cli.identification import identify
    from darc_cli.robot import load_robot

    run = load_run(ref, root, salvage=salvage)
    salvage_used(salvage, [run])
    data = run.data
    cfg = data.config
    if not cfg:
        raise DarcError(f"run {run.run_id} has no config in its MCAP", "re-run it with this version of darc")
    robot = load_robot(cfg.get("robot", "ur5"), urdf=cfg.get("urdf"), ee_frame=cfg.get("ee_frame"))
    parameter_set = cfg.get("controller", {}).get("parameters", "payload+friction")
    controller = cfg.get("controller", {})
    lo = np.array(controller.get("theta_min") or data.theta_min, dtype=float)
    hi = np.array(controller.get("theta_max") or data.theta_max, dtype=float)
    if data.steps < 3:
        raise DarcError(f"run {run.run_id} has {data.steps} recorded steps, too few to identify anything",
                        "identify a longer run")
    fit = identify(robot, parameter_set, data.t, data.q, data.v, data.tau, hi - lo)
    n = data.steps
    has_hat = data.theta_hat.shape[1] == len(fit.names)
    truth = data.theta_true[n - 1] if data.theta_true.shape[1] == len(fit.names) else None
    return {
        "run": run.run_id,
        "names": fit.names,
        "truth": truth,
        "least_squares": fit.theta,
        "darc_final": data.theta_hat[n - 1] if has_hat else None,
        "darc_last_quarter": data.theta_hat[n - max(1, n // 4):].mean(axis=0) if has_hat else None,
        "controller": controller.get("kind", "?"),
        "fit": fit,
        "decimate": data.decimate,
        "widths": hi - lo,
    }


def _cell(x: float | None) -> str:
    return "—" if x is None else f"{x:.5g}"


def _error(x: float | None, truth: float | None, width: float) -> str:
    if x is None or truth is None:
        return "—"
    ref = abs(truth) if abs(truth) >= 0.01 * width else width
    return f"{100 * abs(x - truth) / ref:.3g}"


@user_errors
def identify_command(
    run: Annotated[str, typer.Argument(help="Run id, unique id prefix, or run folder.")],
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: Annotated[bool, typer.Option("--salvage", help="Read a damaged run.mcap up to the damage.")] = False,
) -> None:
    """Batch least squares of the run's parameter set on its recorded (q, q̇, q̈, τ), beside DARC's estimates.

    q̈ is the forward difference of the recorded plant velocity over each control period
    (the interval the applied torque was held), paired with the interval's midpoint state.
    Errors are relative to |θ| (to the bound width where θ ≈ 0), in %.
    """
    nonempty(root, "--root")
    out = identify_run(run, Path(root) if root is not None else None, salvage)
    fit = out["fit"]
    names, truth, ls = out["names"], out["truth"], out["least_squares"]
    final, quarter = out["darc_final"], out["darc_last_quarter"]
    widths = out["widths"] if out["widths"].size == len(names) else np.ones(len(names))
    table = Table(title=f"identification of {out['run']} ({out['controller']})")
    for col in ("parameter", "truth", "least squares", "LS err [%]", "darc final", "darc last ¼", "last ¼ err [%]"):
        table.add_column(col, justify="left" if col == "parameter" else "right")
    for i, name in enumerate(names):
        tv = None if truth is None else float(truth[i])
        fv = None if final is None else float(final[i])
        qv = None if quarter is None else float(quarter[i])
        table.add_row(name, _cell(tv), _cell(float(ls[i])), _error(float(ls[i]), tv, widths[i]), _cell(fv), _cell(qv),
                      _error(qv, tv, widths[i]))
    console.print(table)
    console.print(f"least squares on {fit.samples} samples × 6 joints: residual RMS {fit.residual_rms:.3g} N·m, "
                  f"scaled cond(YᵀY) = {fit.condition:.3g}; q̈: {fit.acceleration}"
                  + (f" (recorded every {out['decimate']} steps: coarser)" if out["decimate"] > 1 else ""))
