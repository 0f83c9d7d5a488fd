"""The tuning spec (docs/tuning.md §1): ``tuning/*.toml`` read into a validated :class:`TuneSpec`.

A spec names the sampler and its seed, the trials per study, the controllers with the gains to
search (a range, a scale and a structure per gain), ``[[train]]`` and ``[[holdout]]`` blocks written
like a campaign's ``[[grid]]`` (list values are axes, other values fixed keys), the objective and the
budget. Bad input is one line naming the key, before any run.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator

from darc_cli.errors import DarcError
from darc_cli.schema import Bool, Int, Num, Str, StrictModel, check_depth, pydantic_error_line, read_toml

__all__ = ["POSITIVE", "SAMPLERS", "SAMPLING", "SCALARS", "STRUCTURE_SIZE", "TUNABLE", "Budget", "GainSearch",
           "Objective", "TuneSpec", "load_tune_spec", "parse_tune_spec", "random_defining", "spec_difference",
           "spec_hash", "study_defining"]

SAMPLERS = ("tpe", "multivariate-tpe", "cmaes", "random")
#: the [controller] gains a search may move: the six-vectors and the nonlinear feedback k_e
TUNABLE = ("K", "Lambda", "k_e", "epsilon", "delta_d", "ct_Kp", "ct_Kd", "gamma_scale")
#: one number each: k_e, and gamma_scale (a multiplier on the robot's default Γ of the adapted set)
SCALARS = ("k_e", "gamma_scale")
#: gains that must be > 0 (positive definite diagonals); delta_d and k_e may be 0
POSITIVE = ("K", "Lambda", "epsilon", "ct_Kp", "ct_Kd", "gamma_scale")
#: how many numbers a structure searches for a six-vector gain
STRUCTURE_SIZE = {"axes": 6, "position-orientation": 2, "scalar": 1}
#: keys of a spec that do not change what a study samples (more trials, other holdout cells continue it)
NOT_STUDY = ("trials", "holdout", "description", "source", "check_defaults")
#: how the tuned study samples: a random-search check of it does not depend on these
SAMPLING = ("sampler", "startup_trials", "polish")


class GainSearch(StrictModel):
    """One searched gain: ``low``/``high`` (a number, or one per searched value), scale and structure."""

    low: Num | list[Num]
    high: Num | list[Num]
    scale: Literal["log", "linear"] = "log"
    structure: Literal["axes", "position-orientation", "scalar"] = "position-orientation"

    def bounds(self) -> list[tuple[float, float]]:
        """(low, high) per searched value."""
        n = STRUCTURE_SIZE[self.structure]
        low = self.low if isinstance(self.low, list) else [self.low] * n
        high = self.high if isinstance(self.high, list) else [self.high] * n
        return list(zip(low, high, strict=True))


class Objective(StrictModel):
    """Geometric mean of position RMS over the training cells, plus ``orientation_weight`` × that of rotation RMS."""

    orientation_weight: Num = Field(0.0, ge=0.0, description="mm per mrad in the objective")
    delay_margin: list[Num] | None = Field(None, min_length=1, description="s, the actuation delays tried, "
                                           "increasing: a second objective, the largest one the trial survives")

    @field_validator("delay_margin")
    @classmethod
    def _increasing(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (v[0] <= 0 or any(b <= a for a, b in itertools.pairwise(v))):
            raise ValueError("give positive delays in increasing order, e.g. [0.002, 0.004, 0.008]")
        return v


class Budget(StrictModel):
    """What every trial must meet in every training cell (docs/tuning.md §3)."""

    noise_multiple: Num = Field(2.0, gt=0.0, description="torque-rate RMS ≤ this × the default-gain PD's")
    saturation: Bool = Field(False, description="false: no saturated step allowed")
    robust_delay: Num = Field(0.004, ge=0.0, description="s, plant.actuation_delay of the robustness variant "
                              "(replacing the cell's own; 0: the cell's own)")
    robust_velocity_cutoff: Num = Field(0.0, ge=0.0, description="Hz, sensing.velocity_cutoff of the variant (0: "
                                        "measured velocity as in the cell)")
    robust_multiple: Num = Field(3.0, gt=0.0, description="RMS in the variant ≤ this × the trial's nominal RMS")
    reference: dict[Str, Any] | None = Field(None, description="config keys the noise reference's default-gain PD "
                                             "runs with, e.g. { \"plant.elasticity.enabled\" = false } (none: "
                                             "the cell as it is)")

    @field_validator("reference")
    @classmethod
    def _no_controller(cls, v: dict[str, Any] | None) -> dict[str, Any] | None:
        said = [k for k in v or {} if k == "controller" or k.startswith("controller.")]
        if said:
            raise ValueError(f"sets '{said[0]}': the reference is the default-gain PD")
        return v

    @property
    def robust(self) -> bool:
        return self.robust_delay > 0 or self.robust_velocity_cutoff > 0


class TuneSpec(StrictModel):
    """A validated tuning spec."""

    name: Str = Field(..., min_length=1, pattern=r"^[A-Za-z0-9][A-Za-z0-9_+.-]*$")
    description: Str = ""
    sampler: Literal["tpe", "multivariate-tpe", "cmaes", "random"] = "tpe"
    seed: Int = Field(0, ge=0, lt=2**32)
    trials: Int = Field(40, ge=1, le=100000, description="per study (controller × robot), the defaults included")
    batch: Int = Field(4, ge=1, le=256, description="trials asked together per study: same batch, same trials, "
                       "whatever the workers")
    startup_trials: Int | None = Field(None, ge=1, description="TPE's random trials before its models (default: "
                                       "a quarter of trials, at most 10)")
    polish: Num | None = Field(None, gt=0.0, lt=1.0, description="the share of trials, last, sampled around the "
                                 "best feasible trial so far (a local search; default none)")
    controllers: dict[Str, dict[Str, GainSearch]] = Field(..., min_length=1)
    train: list[dict[Str, Any]] = Field(..., min_length=1)
    objective: Objective = Objective()
    budget: Budget = Budget()
    holdout: list[dict[Str, Any]] = Field(default_factory=list)
    check_defaults: Bool = Field(True, description="refuse, before any trial, a budget no controller's defaults "
                                 "meet in some training cell")
    source: Str = "tuning spec"

    @field_validator("controllers")
    @classmethod
    def _some_gain(cls, v: dict[str, dict[str, GainSearch]]) -> dict[str, dict[str, GainSearch]]:
        for name, gains in v.items():
            if not gains:
                raise ValueError(f"controller '{name}' searches no gain: give at least one, e.g. K = {{ low = 50, "
                                 "high = 2000 }")
        return v


def _check_gain(source: str, controller: str, gain: str, search: GainSearch, allowed: tuple[str, ...]) -> None:
    where = f"{source}: controllers.{controller}.{gain}"
    if gain not in allowed:
        close = difflib.get_close_matches(gain, allowed, n=1)
        raise DarcError(f"{where}: '{gain}' is not a gain {controller} reads",
                        f"did you mean '{close[0]}'?" if close else f"{controller} reads: {', '.join(allowed)}")
    if gain in SCALARS and search.structure != "scalar":
        raise DarcError(f"{where}: {gain} is one number, not a six-vector", 'use structure = "scalar"')
    n = STRUCTURE_SIZE[search.structure]
    for side in ("low", "high"):
        value = getattr(search, side)
        if isinstance(value, list) and len(value) != n:
            raise DarcError(f"{where}.{side} has {len(value)} values; structure '{search.structure}' searches {n}",
                            f"give one number or {n}")
    for low, high in search.bounds():
        if not low < high:
            raise DarcError(f"{where}: the range [{low:g}, {high:g}] is empty or inverted", "give low < high")
        if gain in POSITIVE and low <= 0:
            raise DarcError(f"{where}.low = {low:g}: {gain} must be positive definite", "give low > 0")
        if low < 0:
            raise DarcError(f"{where}.low = {low:g}: {gain} must be ≥ 0", "give low ≥ 0")
        if search.scale == "log" and low <= 0:
            raise DarcError(f"{where}.low = {low:g} on a log scale", 'give low > 0, or scale = "linear"')


def _controller_gains(source: str, name: str) -> tuple[str, ...]:
    """The tunable gains controller ``name`` reads (refusing a name that is no controller)."""
    from darc_cli.control.registry import lookup

    try:
        info = lookup(name)
    except DarcError as err:
        raise DarcError(f"{source}: controllers.{name}: {err}".split("; ")[0],
                        "name a built-in (darc controllers lists them) or a plugin") from None
    reads = set(info.law.gains) | ({"gamma_scale"} if "gamma" in info.law.gains else set())
    return tuple(g for g in TUNABLE if g in reads)


def parse_tune_spec(data: dict[str, Any], source: str = "tuning spec") -> TuneSpec:
    """Validate a parsed tuning TOML; every gain is checked against the controller that reads it."""
    check_depth(data, source)
    for key in ("train", "holdout"):
        if isinstance(data.get(key), dict):  # [train] is one block, [[train]] several
            data = data | {key: [data[key]]}
    try:
        spec = TuneSpec.model_validate(data | {"source": source})
    except ValidationError as err:
        raise DarcError(pydantic_error_line(source, err), "fix the tuning spec") from None
    if spec.objective.delay_margin is not None and spec.sampler == "cmaes":
        raise DarcError(f"{source}: objective.delay_margin makes two objectives; CMA-ES optimizes one",
                        'use sampler = "tpe", "multivariate-tpe" or "random"')
    for name, gains in spec.controllers.items():
        allowed = _controller_gains(source, name)
        for gain, search in gains.items():
            _check_gain(source, name, gain, search, allowed)
    for key in ("train", "holdout"):
        for i, block in enumerate(getattr(spec, key)):
            said = [k for k in block if k == "controller" or k.startswith("controller.")]
            if said:
                raise DarcError(f"{source}: {key}[{i}] sets '{said[0]}': the controller is what is tuned",
                                "set the gains under [controllers.<name>], not in a cell")
    return spec


def load_tune_spec(path: str | Path) -> TuneSpec:
    """Read and validate a tuning spec file."""
    path = Path(path)
    if path.is_dir():
        raise DarcError(f"{path} is a folder", "give a tuning spec TOML file")
    return parse_tune_spec(read_toml(path, "tuning spec"), str(path))


def study_defining(spec: TuneSpec) -> dict[str, Any]:
    """What the studies' trials depend on (the spec without trials, holdout and description)."""
    # exclude_none: an unset budget.reference leaves the hash of a spec written before it unchanged
    return spec.model_dump(mode="json", exclude=set(NOT_STUDY), exclude_none=True)


def random_defining(defining: dict[str, Any]) -> dict[str, Any]:
    """What a random-search check's trials depend on: the study-defining part without how the tuned study samples."""
    return {k: v for k, v in defining.items() if k not in SAMPLING}


def spec_hash(spec: TuneSpec) -> str:
    return hashlib.sha256(json.dumps(study_defining(spec), sort_keys=True).encode()).hexdigest()[:12]


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out |= _flat(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    if isinstance(data, list) and any(isinstance(v, dict) for v in data):
        out = {}
        for i, v in enumerate(data):
            out |= _flat(v, f"{prefix}[{i}]")
        return out
    return {prefix: data}


def spec_difference(stored: dict[str, Any], now: dict[str, Any]) -> str | None:
    """The first key where two study-defining dicts differ, as ``key: stored → now`` (None if equal)."""
    a, b = _flat(stored), _flat(now)
    for key in sorted(set(a) | set(b)):
        if a.get(key, "(unset)") != b.get(key, "(unset)"):
            return f"{key}: {json.dumps(a.get(key, '(unset)'))} in the study, {json.dumps(b.get(key, '(unset)'))} now"
    return None
