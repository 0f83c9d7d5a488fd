"""Grid × Monte Carlo → fully resolved runs with stable keys (docs/design.md §7).

Every run is resolved by darc's own :func:`~darc_cli.config.resolve_config` here, before
anything runs, so a sample outside the physical range (a mass above the rated payload,
negative friction) is refused at load time, not discovered in a worker. A run's key is
a hash of its resolved config TOML: the same config gets the same key in any campaign,
order or machine. Monte Carlo samples are paired: sample ``i`` has the same drawn plant
values and the same run seed under every grid point (common random numbers), so
``RMS_darc / RMS_pd`` per sample is meaningful.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from darc_cli.campaigns.spec import CampaignSpec, Distribution
from darc_cli.config import RunConfig, dump_toml, resolve_config
from darc_cli.errors import DarcError
from darc_cli.limits import check_memory

__all__ = ["MAX_RUNS_WITHOUT_YES", "Run", "check_size", "config_key", "expand", "resolve_point", "sample_values"]

#: a campaign larger than this needs an explicit ``--yes`` (a typo in an axis can mean a day of CPU)
MAX_RUNS_WITHOUT_YES = 5000
#: how many grid points the support of each distribution is checked against (every sample is checked anyway)
_SUPPORT_POINTS = 200
#: bytes the plan holds per run (its resolved config TOML, ≈ 2.4 kB, and its keys; ≈ 3.9 kB measured, doubled)
RUN_BYTES = 8192


@dataclass(frozen=True)
class Run:
    """One fully resolved run of a campaign and what identifies it in the table."""

    index: int  # position in the expansion (the table's row order)
    key: str  # hash of the resolved config TOML
    config_toml: str
    swept: dict[str, Any]  # the grid and sampled values of this run, by dotted key
    sample: int  # Monte Carlo sample index (0 without Monte Carlo)
    cell: str  # robot · scenario (· other non-controller axes): the report's unit
    pair: str  # what the same run under another controller shares (cell, seed, sample)
    robot: str
    controller: str
    scenario: str
    trajectory: str
    seed: int
    duration: float
    steps: int


def config_key(cfg: RunConfig) -> tuple[str, str]:
    """``(key, toml)``: the resolved config's TOML (as a run folder's config.toml) and its hash."""
    toml = dump_toml(cfg.model_dump(mode="json", exclude_none=True))
    return hashlib.sha256(toml.encode()).hexdigest()[:16], toml


def check_size(spec: CampaignSpec, yes: bool) -> int:
    """Refuse a campaign above :data:`MAX_RUNS_WITHOUT_YES` runs unless ``yes``, and one whose plan would
    not fit in memory even so (before resolving any)."""
    n = spec.run_count_bound()
    check_memory(n * RUN_BYTES, f"{spec.source}: the campaign has {n:,} runs; planning them (≈ {RUN_BYTES // 1024} KiB "
                 "each)", "shrink the grid or samples")
    if n > MAX_RUNS_WITHOUT_YES and not yes:
        raise DarcError(f"{spec.source}: the campaign has {n:,} runs (more than {MAX_RUNS_WITHOUT_YES:,})",
                        "shrink the grid or samples, or pass --yes to run them all")
    return n


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise DarcError(f"'{dotted}' goes below a value", "fix the key")
    node[leaf] = value


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _python(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return [_python(v) for v in x.tolist()]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _draw(dist: Distribution, rng: np.random.Generator, n: int) -> list[Any]:
    if dist.uniform is not None:
        lo, hi = (np.asarray(x, float) for x in dist.uniform)
        return [_python(x) for x in rng.uniform(lo, hi, (n, *lo.shape))]
    if dist.loguniform is not None:
        lo, hi = np.log(dist.loguniform)
        return [float(x) for x in np.exp(rng.uniform(lo, hi, n))]
    if dist.choice is not None:
        return [dist.choice[int(i)] for i in rng.integers(0, len(dist.choice), n)]
    mu, sigma = dist.normal  # type: ignore[misc]
    lo = -np.inf if dist.min is None else dist.min
    hi = np.inf if dist.max is None else dist.max
    out = np.empty(0)
    for _ in range(1000):  # truncation by rejection keeps the normal's shape inside [min, max]
        x = rng.normal(mu, sigma, 2 * n + 16)
        out = np.concatenate([out, x[(x >= lo) & (x <= hi)]])
        if out.size >= n:
            return [float(v) for v in out[:n]]
    raise DarcError(f"normal = [{mu}, {sigma}] has almost no mass inside [{lo}, {hi}]", "widen min/max or move mu")


def sample_values(spec: CampaignSpec) -> list[dict[str, Any]]:
    """The Monte Carlo samples: one dict of drawn values per sample (``[{}]`` without Monte Carlo).

    Each key is drawn from its own stream (seeded by the campaign seed and the key), so adding
    a distribution does not change the values drawn for the others.
    """
    mc = spec.monte_carlo
    if mc is None:
        return [{}]
    samples: list[dict[str, Any]] = [{} for _ in range(mc.samples)]
    for key, dist in mc.distributions.items():
        stream = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")
        rng = np.random.default_rng([mc.seed, stream])
        for i, value in enumerate(_draw(dist, rng, mc.samples)):
            samples[i][key] = _python(value)
    if mc.vary_seed and "seed" not in spec.axes and "seed" not in mc.distributions:
        seeds = np.random.SeedSequence(mc.seed).generate_state(mc.samples, np.uint64) >> np.uint64(1)
        for i in range(mc.samples):
            samples[i]["seed"] = int(seeds[i])
    return samples


def _grid_points(spec: CampaignSpec) -> list[dict[str, Any]]:
    points = [dict(zip(block, values, strict=True)) for block in spec.grid
              for values in itertools.product(*block.values())]

    def excluded(point: dict[str, Any]) -> bool:
        return any(all(k in point and point[k] == v for k, v in ex.items()) for ex in spec.exclude)

    return [p for p in points if not excluded(p)]


def resolve_point(spec: CampaignSpec, values: dict[str, Any], what: str) -> RunConfig:
    overrides = dict(spec.config)
    layer: dict[str, Any] = {}
    for key, value in values.items():
        _set(layer, key, value)
    overrides = _merge(overrides, layer)
    try:
        cfg, _ = resolve_config(spec.base, overrides)
    except DarcError as err:
        raise DarcError(f"{spec.source}: {what}: {err}", "fix the spec's base, axes or distributions") from None
    return cfg


def _label(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v)


def _check_support(spec: CampaignSpec, points: list[dict[str, Any]]) -> None:
    """Each distribution's bounds against the config, so an unphysical range is refused as a range."""
    if spec.monte_carlo is None:
        return
    for key, dist in spec.monte_carlo.distributions.items():
        for point in points[:_SUPPORT_POINTS]:
            for value in dist.support():
                where = ", ".join(f"{k} = {_label(v)}" for k, v in point.items())
                resolve_point(spec, point | {key: value},
                         f"monte_carlo '{key}' reaches {value!r} ({dist.kind}){' at ' + where if where else ''}")


def expand(spec: CampaignSpec) -> list[Run]:
    """Every run of the campaign, resolved and keyed, in a fixed order (grid points, then samples)."""
    points = _grid_points(spec)
    if not points:
        raise DarcError(f"{spec.source}: exclude removes every grid point", "exclude fewer points")
    _check_support(spec, points)
    samples = sample_values(spec)
    runs: list[Run] = []
    seen: dict[str, int] = {}
    cell_axes = [k for k in spec.axes if k not in ("controller.kind", "robot", "scenario", "seed")]
    for point in points:
        for s, drawn in enumerate(samples):
            values = point | drawn
            where = ", ".join(f"{k} = {_label(v)}" for k, v in values.items()) or "the base config"
            cfg = resolve_point(spec, values, f"run {len(runs)} ({where})")
            key, toml = config_key(cfg)
            if key in seen:
                raise DarcError(f"{spec.source}: run {len(runs)} ({where}) is the same config as run {seen[key]}",
                                "remove the axis value or distribution that changes nothing")
            seen[key] = len(runs)
            cell = " · ".join([cfg.robot, cfg.scenario,
                               *(f"{k}={_label(point[k])}" for k in cell_axes if k in point)])
            runs.append(Run(index=len(runs), key=key, config_toml=toml, swept=values, sample=s, cell=cell,
                            pair=f"{cell} | seed {cfg.seed} | sample {s}", robot=cfg.robot,
                            controller=cfg.controller.name, scenario=cfg.scenario, trajectory=cfg.trajectory,
                            seed=cfg.seed, duration=float(cfg.duration or 0.0), steps=cfg.steps()))
    return runs
