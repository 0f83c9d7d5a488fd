"""Training and holdout cells, and a trial's gains on a cell as a run task (docs/tuning.md §2).

A ``[[train]]`` or ``[[holdout]]`` block is a campaign grid: its list values are axes (robots ×
scenarios × trajectories × seeds …), its other values fixed config keys (``duration = 3.0``).
Each expanded run is a cell. A trial runs every training cell as it is (*nominal*) and, when the
budget asks for it, in its robustness variant (the budget's actuation delay and estimated velocity).
Every config is resolved by darc's own resolver here, in the parent, so a cell or gain that does
not resolve is refused before any run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from darc_cli.campaigns.expand import config_key, expand, resolve_point
from darc_cli.campaigns.spec import CampaignSpec, parse_spec
from darc_cli.campaigns.worker import Task
from darc_cli.errors import DarcError
from darc_cli.tuning.spec import Budget

__all__ = ["Cell", "cell_task", "check_variant", "expand_cells"]


@dataclass(frozen=True)
class Cell:
    """One training or holdout run, before a controller is chosen."""

    label: str  # robot · scenario · trajectory · seed: the unit the budget is met in
    group: str  # robot · scenario · trajectory: the report's cell (seeds are its pairs)
    robot: str
    values: dict[str, Any]  # the block's swept values
    spec: CampaignSpec  # the block as a campaign (its fixed keys are the base config)
    gammas: dict[str, tuple[float, ...]] = field(default_factory=dict, compare=False, repr=False)
    # the robot's default Γ per controller and extra keys: resolved once, not for every trial

    def default_gamma(self, values: dict[str, Any], what: str) -> tuple[float, ...]:
        """The default Γ of the adapted set that ``values`` (this cell's with a controller and ``extra``, no
        gains) resolve to."""
        base = {k: v for k, v in values.items() if k != "controller.gamma"}
        key = json.dumps(base, sort_keys=True, default=str)
        if key not in self.gammas:
            self.gammas[key] = tuple(resolve_point(self.spec, base, what).controller.gamma or ())
        return self.gammas[key]


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def _block_spec(block: dict[str, Any], where: str) -> CampaignSpec:
    axes = {k: v for k, v in block.items() if isinstance(v, list) and k not in ("plant.initial_offset",)}
    fixed = _nest({k: v for k, v in block.items() if k not in axes})
    return parse_spec({"name": "cells", **fixed, "grid": axes or [{}]}, where)


def expand_cells(blocks: list[dict[str, Any]], source: str, kind: str) -> list[Cell]:
    """Every cell of ``blocks`` (``kind``: train or holdout), in block then grid order, each once."""
    cells: list[Cell] = []
    seen: set[str] = set()
    for i, block in enumerate(blocks):
        where = f"{source} [{kind}][{i}]"
        spec = _block_spec(block, where)
        for run in expand(spec):
            label = f"{run.robot} · {run.scenario} · {run.trajectory} · seed {run.seed}"
            if run.duration:
                label += f" · {run.duration:g} s"
            if label in seen:
                continue
            seen.add(label)
            cells.append(Cell(label, f"{run.robot} · {run.scenario} · {run.trajectory}", run.robot, dict(run.swept),
                              spec))
    if not cells:
        raise DarcError(f"{source}: [{kind}] has no cell", "give robots, scenarios, trajectories and seeds")
    return cells


def cell_task(cell: Cell, controller: str, gains: dict[str, Any], budget: Budget | None = None,
              index: int = 0, extra: dict[str, Any] | None = None) -> Task:
    """The task of ``controller`` with ``gains`` (``{}``: the robot's defaults) on ``cell`` (with ``extra``
    config keys); with ``budget``, its robustness variant."""
    base = dict(cell.values) | dict(extra or {}) | {"controller.kind": controller}
    values = base | {f"controller.{g}": v for g, v in gains.items() if g != "gamma_scale"}
    if "gamma_scale" in gains:  # Γ = scale × the robot's default Γ of the cell's adapted set
        default = cell.default_gamma(base, f"{cell.label}, {controller}")
        values["controller.gamma"] = [float(gains["gamma_scale"]) * g for g in default]
    what = f"{cell.label}, {controller}" + (" (budget.reference)" if extra else "")
    if budget is not None:
        if budget.robust_delay > 0:  # the variant's delay replaces the cell's own (not added to it); 0 keeps it
            values["plant.actuation_delay"] = budget.robust_delay
        if budget.robust_velocity_cutoff > 0:
            values["sensing.velocity_cutoff"] = budget.robust_velocity_cutoff
        what += " (robustness variant)"
    cfg = resolve_point(cell.spec, values, what)
    key, toml = config_key(cfg)
    return Task(index=index, key=key, config_toml=toml)


def check_variant(budget: Budget, cells: list[Cell], source: str, margin: list[float] | None = None) -> None:
    """Refuse a robustness variant (or a delay-margin delay) with less actuation delay than a training cell
    has of its own (the variant's delay replaces the cell's): it would test the trial on an easier plant."""
    given = [("budget.robust_delay", budget.robust_delay)] if budget.robust_delay > 0 else []
    given += [("objective.delay_margin", margin[0])] if margin else []
    if not given:
        return
    for cell in cells:
        own = resolve_point(cell.spec, dict(cell.values), cell.label).plant.actuation_delay
        for key, delay in given:
            if delay < own:
                raise DarcError(f"{source}: {key} = {delay:g} s is below training cell {cell.label}'s own actuation "
                                f"delay ({own:g} s): the variant's delay replaces the cell's, so it would have less "
                                "delay than nominal",
                                f"give delays ≥ {own:g}" + (", or 0 to keep the cell's own" if "robust" in key else ""))
