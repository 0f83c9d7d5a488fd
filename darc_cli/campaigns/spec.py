"""Campaign spec (docs/design.md §7): ``campaigns/*.toml`` read into a validated :class:`CampaignSpec`.

A spec is a ``name``, a base config (the spec's own top-level keys, exactly those of a
config.toml, and/or ``base = "path/to/config.toml"``), a ``[grid]`` of dotted RunConfig
keys with lists of values (or several ``[[grid]]`` blocks: the union of their products),
an optional ``[monte_carlo]`` with ``samples``, ``seed`` and a distribution per dotted
key, and an optional ``exclude`` list of partial grid points.
Every key is checked against :class:`~darc_cli.config.RunConfig`; a misspelt one is
named with its probable spelling.
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from darc_cli.config import RunConfig
from darc_cli.errors import DarcError
from darc_cli.schema import StrictModel, check_depth, pydantic_error_line, read_toml

__all__ = ["CampaignSpec", "Distribution", "MonteCarlo", "check_dotted", "load_spec", "parse_spec"]

#: keys of a spec that are the campaign's own; every other top-level key is base config
CAMPAIGN_KEYS = ("name", "description", "base", "grid", "monte_carlo", "exclude")


class Distribution(StrictModel):
    """One sampled key: exactly one of ``uniform``, ``normal`` (with optional ``min``/``max``
    truncation), ``loguniform``, ``choice``."""

    uniform: tuple[float, float] | tuple[list[float], list[float]] | None = Field(
        None, description="[a, b]; for a vector key [[a1, a2, …], [b1, b2, …]], drawn per component")
    normal: tuple[float, float] | None = Field(None, description="[mu, sigma]")
    loguniform: tuple[float, float] | None = None
    choice: list[Any] | None = None
    min: float | None = None
    max: float | None = None

    @model_validator(mode="after")
    def _one(self) -> Distribution:
        given = [k for k in ("uniform", "normal", "loguniform", "choice") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("needs exactly one of uniform, normal, loguniform, choice "
                             f"(got {', '.join(given) or 'none'})")
        kind = given[0]
        if (self.min is not None or self.max is not None) and kind != "normal":
            raise ValueError("min/max truncate a normal distribution only")
        if kind == "uniform":
            lo, hi = (np.atleast_1d(np.asarray(x, float)) for x in self.uniform)  # type: ignore[union-attr]
            if lo.shape != hi.shape or not (lo < hi).all():
                raise ValueError(f"uniform = [a, b] needs a < b, component by component (got {list(self.uniform)})")  # type: ignore[arg-type]
        if kind == "loguniform" and not 0 < self.loguniform[0] < self.loguniform[1]:  # type: ignore[index]
            raise ValueError(f"loguniform = [a, b] needs 0 < a < b (got {list(self.loguniform)})")  # type: ignore[arg-type]
        if kind == "normal":
            sigma = self.normal[1]  # type: ignore[index]
            if sigma <= 0:
                raise ValueError(f"normal = [mu, sigma] needs sigma > 0 (got {sigma})")
            if self.min is not None and self.max is not None and not self.min < self.max:
                raise ValueError(f"min {self.min} must be below max {self.max}")
        if kind == "choice" and not self.choice:
            raise ValueError("choice needs at least one value")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("uniform", "normal", "loguniform", "choice") if getattr(self, k) is not None)

    def support(self) -> list[Any]:
        """Values that bound what this distribution can draw (checked against the config at load time).

        An untruncated normal side is probed at 6 σ: a draw beyond it has odds below 1e-9.
        """
        if self.uniform is not None:
            return list(self.uniform)
        if self.loguniform is not None:
            return list(self.loguniform)
        if self.choice is not None:
            return list(self.choice)
        mu, sigma = self.normal  # type: ignore[misc]
        return [self.min if self.min is not None else mu - 6 * sigma,
                self.max if self.max is not None else mu + 6 * sigma]


class MonteCarlo(StrictModel):
    samples: int = Field(..., ge=1, description="samples, each run under every grid point (paired)")
    seed: int = Field(0, ge=0, lt=2**63, description="seed of the sampler (and of each sample's run seed)")
    vary_seed: bool = Field(True, description="give each sample its own run seed (unless seed is a grid axis)")
    distributions: dict[str, Distribution] = Field(default_factory=dict)


class CampaignSpec(StrictModel):
    """A validated campaign: base config, grid axes, Monte Carlo distributions, exclusions."""

    name: str = Field(..., min_length=1, pattern=r"^[A-Za-z0-9][A-Za-z0-9_+.-]*$")
    description: str = ""
    base: str | None = Field(None, description="a config TOML the base starts from (resolved against the spec)")
    config: dict[str, Any] = Field(default_factory=dict, description="base config keys (the spec's top level)")
    grid: list[dict[str, list[Any]]] = Field(
        default_factory=lambda: [{}], description="blocks of axes: each a product, the campaign their union")
    monte_carlo: MonteCarlo | None = None
    exclude: list[dict[str, Any]] = Field(default_factory=list, description="grid points to leave out")
    source: str = Field("campaign", description="the file it came from (for messages)")

    @field_validator("grid", mode="before")
    @classmethod
    def _blocks(cls, grid: Any) -> Any:
        return [grid] if isinstance(grid, dict) else grid  # [grid] is one block, [[grid]] several

    @field_validator("grid")
    @classmethod
    def _axes(cls, grid: list[dict[str, list[Any]]]) -> list[dict[str, list[Any]]]:
        if not grid:
            raise ValueError("has no block: give [grid] axes or leave it out")
        for block in grid:
            for key, values in block.items():
                if not values:
                    raise ValueError(f"axis '{key}' is empty: give it at least one value")
                if len({_hashable(v) for v in values}) != len(values):
                    raise ValueError(f"axis '{key}' repeats a value: each grid point would run twice")
        return grid

    @property
    def axes(self) -> list[str]:
        """Every grid axis, in the order the blocks first name them."""
        return list(dict.fromkeys(k for block in self.grid for k in block))

    def grid_size(self) -> int:
        return sum(math.prod(len(v) for v in block.values()) for block in self.grid)

    def run_count_bound(self) -> int:
        """Runs before exclusions (what the size check refuses)."""
        return self.grid_size() * (self.monte_carlo.samples if self.monte_carlo else 1)


def _hashable(v: Any) -> Any:
    return tuple(_hashable(x) for x in v) if isinstance(v, list | tuple) else repr(v)


def _submodel(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside ``annotation`` (``PlantConfig``, ``X | None``), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        for arg in typing.get_args(annotation):
            found = _submodel(arg)
            if found is not None:
                return found
    return None


def _leaf_keys(model: type[BaseModel] = RunConfig, prefix: str = "") -> list[str]:
    """Every dotted key that names a config value (``plant.payload.mass``, ``controller.K``, …)."""
    out = []
    for name, info in model.model_fields.items():
        sub = _submodel(info.annotation)
        out += _leaf_keys(sub, f"{prefix}{name}.") if sub is not None else [f"{prefix}{name}"]
    return out


def check_dotted(key: str, where: str) -> None:
    """Refuse a dotted key that is not a RunConfig field, naming the probable one."""
    model: type[BaseModel] | None = RunConfig
    parts = key.split(".")
    for i, part in enumerate(parts):
        if model is None:
            raise DarcError(f"{where}: '{key}' goes below '{'.'.join(parts[:i])}', which is a value, not a table",
                            "use a key that names a config value")
        fields = model.model_fields
        if part not in fields:
            close = difflib.get_close_matches(key, _leaf_keys(), n=1) or [
                ".".join([*parts[:i], c]) for c in difflib.get_close_matches(part, list(fields), n=1)]
            prefix = ".".join(parts[:i])
            hint = f"did you mean '{close[0]}'?" if close else (
                f"known keys{' under ' + prefix if prefix else ''}: {', '.join(fields)}")
            raise DarcError(f"{where}: '{key}' is not a config key", hint)
        model = _submodel(fields[part].annotation)
    if model is not None:
        raise DarcError(f"{where}: '{key}' is a table, not a value", f"sweep one of its keys ('{key}.…')")


def _check_nested(data: dict[str, Any], where: str, model: type[BaseModel] = RunConfig, prefix: str = "") -> None:
    """Unknown keys of a nested config dict, with a suggestion (pydantic's message has none)."""
    for key, value in data.items():
        fields = model.model_fields
        dotted = f"{prefix}{key}"
        if key not in fields:
            candidates = list(fields) + (list(CAMPAIGN_KEYS) if not prefix else [])
            close = difflib.get_close_matches(key, candidates, n=1)
            hint = f"did you mean '{prefix}{close[0]}'?" if close else "remove it"
            raise DarcError(f"{where}: '{dotted}' is not a campaign or config key", hint)
        sub = _submodel(fields[key].annotation)
        if sub is not None and isinstance(value, dict):
            _check_nested(value, where, sub, f"{dotted}.")


def parse_spec(data: dict[str, Any], source: str = "campaign", root: Path | None = None) -> CampaignSpec:
    """Validate a spec dict (a parsed campaign TOML); ``root`` resolves a relative ``base``."""
    check_depth(data, source)  # a dict handed to the library is walked recursively below
    data = dict(data)
    config = {k: data.pop(k) for k in list(data) if k not in CAMPAIGN_KEYS}
    _check_nested(config, source)
    mc = data.get("monte_carlo")
    if isinstance(mc, dict):  # distributions are the table's other keys: `"plant.payload.mass" = { uniform = … }`
        own = {"samples", "seed", "vary_seed"}
        data["monte_carlo"] = {k: v for k, v in mc.items() if k in own} | {
            "distributions": {k: v for k, v in mc.items() if k not in own}}
        for key, dist in data["monte_carlo"]["distributions"].items():
            if not isinstance(dist, dict):
                close = difflib.get_close_matches(key, sorted(own), n=1)
                hint = f"did you mean '{close[0]}'?" if close else "give a table such as { uniform = [a, b] }"
                raise DarcError(f"{source}: monte_carlo '{key}' = {dist!r} is not a distribution", hint)
    if isinstance(data.get("base"), str) and root is not None:
        base = Path(data["base"]).expanduser()
        data["base"] = str(base if base.is_absolute() else (root / base).resolve())
    try:
        spec = CampaignSpec.model_validate(data | {"config": config, "source": source})
    except ValidationError as err:
        raise DarcError(pydantic_error_line(source, err), "fix the campaign spec") from None
    for key in spec.axes:
        check_dotted(key, f"{source} [grid]")
    if spec.monte_carlo is not None:
        for key in spec.monte_carlo.distributions:
            check_dotted(key, f"{source} [monte_carlo]")
            if key in spec.axes:
                raise DarcError(f"{source}: '{key}' is both a grid axis and sampled", "keep it in one of the two")
    for i, point in enumerate(spec.exclude):
        for key, value in point.items():
            if key not in spec.axes:
                close = difflib.get_close_matches(key, spec.axes, n=1)
                raise DarcError(f"{source}: exclude[{i}] names '{key}', which is not a grid axis",
                                f"did you mean '{close[0]}'?" if close else "name grid axes only")
            on_axis = [v for block in spec.grid for v in block.get(key, [])]
            if _hashable(value) not in {_hashable(v) for v in on_axis}:
                raise DarcError(f"{source}: exclude[{i}] '{key}' = {value!r} is not on that axis",
                                f"choose one of {on_axis}")
    return spec


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate ``campaigns/<name>.toml`` (or any path)."""
    path = Path(path)
    if path.is_dir():
        raise DarcError(f"{path} is a folder", "give a campaign TOML file")
    data = read_toml(path, "campaign")
    return parse_spec(data, str(path), path.resolve().parent)
