"""Run configuration: one validated object (DESIGN.md §5, first stage).

Resolution order, later wins: field defaults ← robot TOML (gains, bounds,
friction) ← scenario preset (``scenarios/<name>.toml``) ← ``--config FILE`` ←
CLI flags. :func:`resolve_config` returns a :class:`RunConfig` with every
value explicit; written back with :func:`dump_toml` it reproduces the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from darc_cli.errors import DarcError
from darc_cli.robot import Robot, load_robot, pydantic_error_line, read_toml
from darc_cli.taskspace import ParameterSet

__all__ = [
    "CONTROLLERS",
    "ControllerConfig",
    "DisturbanceConfig",
    "PayloadConfig",
    "PlantConfig",
    "RunConfig",
    "SensingConfig",
    "StopConfig",
    "dump_toml",
    "load_scenario",
    "resolve_config",
    "scenarios_dir",
    "shipped_scenarios",
]

CONTROLLERS = ("pd", "nonlinear", "computed-torque", "darc")
ControllerKind = Literal["pd", "nonlinear", "computed-torque", "darc"]
Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ControllerConfig(_Strict):
    """Controller choice and gains (DESIGN.md §3). Unset gains come from the robot TOML."""

    kind: ControllerKind = "darc"
    parameters: ParameterSet = Field("payload+friction", description="adapted set θ (§2)")
    K: Vec6 | None = None
    Lambda: Vec6 | None = None
    k_e: float | None = Field(None, ge=0.0)
    epsilon: Vec6 | None = None
    delta_d: Vec6 | None = None
    ct_Kp: Vec6 | None = None
    ct_Kd: Vec6 | None = None
    gamma: tuple[float, ...] | None = Field(None, description="Γ diagonal, one per θ")
    theta_min: tuple[float, ...] | None = None
    theta_max: tuple[float, ...] | None = None
    theta_nominal: tuple[float, ...] | None = Field(None, description="θ̂(0), inside the bounds")
    gravity_compensation: bool = Field(True, description="PD adds nominal G_x (industrial practice)")

    @field_validator("K", "Lambda", "epsilon", "ct_Kp", "ct_Kd")
    @classmethod
    def _positive_definite(cls, v: Vec6 | None, info: Any) -> Vec6 | None:
        if v is not None and min(v) <= 0:
            raise ValueError(f"must be positive definite: every diagonal entry > 0 (got {list(v)})")
        return v

    @field_validator("delta_d")
    @classmethod
    def _nonnegative(cls, v: Vec6 | None) -> Vec6 | None:
        if v is not None and min(v) < 0:
            raise ValueError(f"must be ≥ 0 (got {list(v)})")
        return v

    @field_validator("gamma")
    @classmethod
    def _gamma(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and min(v) < 0:
            raise ValueError(f"Γ must be ≥ 0, a diagonal positive semi-definite gain (got {list(v)})")
        return v


class PayloadConfig(_Strict):
    """The true load on the EE (controller does not know it): EE frame, SI."""

    mass: float | None = Field(None, ge=0.0, description="kg")
    mass_fraction: float | None = Field(None, ge=0.0, description="mass as a fraction of the rated payload")
    com: Vec3 = (0.0, 0.0, 0.05)
    inertia: Vec6 = Field((0.0,) * 6, description="about the COM: Ixx Iyy Izz Ixy Ixz Iyz")
    pick_time: float | None = Field(None, ge=0.0, description="attached at this time (None: from start)")
    place_time: float | None = Field(None, gt=0.0, description="removed at this time (None: never)")

    @model_validator(mode="after")
    def _times(self) -> PayloadConfig:
        if self.pick_time is not None and self.place_time is not None and self.place_time <= self.pick_time:
            raise ValueError("place_time must come after pick_time")
        return self

    @field_validator("inertia")
    @classmethod
    def _physical(cls, v: Vec6) -> Vec6:
        """A rigid body's inertia: symmetric positive semi-definite, principal moments obeying the triangle rule."""
        ixx, iyy, izz, ixy, ixz, iyz = v
        moments = np.linalg.eigvalsh(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
        tol = 1e-12 * max(1.0, float(np.abs(moments).max()))
        if moments[0] < -tol:
            raise ValueError(f"is not positive semi-definite (principal moments {np.round(moments, 6).tolist()})")
        if moments[2] > moments[0] + moments[1] + tol:
            raise ValueError(f"violates the triangle inequality I3 ≤ I1 + I2 (principal moments "
                             f"{np.round(moments, 6).tolist()}): no rigid body has it")
        return v


class PlantConfig(_Strict):
    """The simulated truth (DESIGN.md §4)."""

    payload: PayloadConfig = PayloadConfig()
    link_scale: Vec6 = Field((1.0,) * 6, description="scale on each link's inertial parameters")
    friction_scale: float = Field(1.0, ge=0.0, description="× the robot's default plant friction")
    viscous: Vec6 | None = None
    coulomb: Vec6 | None = None
    coulomb_v_s: float | None = Field(
        None, gt=0.0, description="rad/s, the plant's Coulomb smoothing tanh(q̇/v_s) (None: the robot's v_s, "
        "the regressor's: DESIGN.md §8)")
    substeps: int = Field(1, ge=1, le=100, description="RK4 steps per control period")
    initial_offset: Vec6 = Field((0.0,) * 6, description="q(0) − q_d(0), rad: start off the reference")
    saturation: bool = True

    @field_validator("link_scale")
    @classmethod
    def _scale(cls, v: Vec6) -> Vec6:
        if min(v) <= 0:
            raise ValueError(f"link scales must be > 0 (got {list(v)})")
        return v

    @field_validator("viscous", "coulomb")
    @classmethod
    def _dissipative(cls, v: Vec6 | None) -> Vec6 | None:
        if v is not None and min(v) < 0:
            raise ValueError(f"friction coefficients must be ≥ 0: negative friction adds energy (got {list(v)})")
        return v


class DisturbanceConfig(_Strict):
    """External EE wrench d(t) of Eq. 1, world frame (N, N·m), sampled at the control rate."""

    kind: Literal["none", "constant", "step", "sine", "impulse", "random"] = "none"
    wrench: Vec6 = Field((0.0,) * 6, description="amplitude (random: standard deviation)")
    start: float = Field(0.0, ge=0.0, description="s")
    duration: float | None = Field(None, gt=0.0, description="step/impulse length, s (None: to the end)")
    frequency: float = Field(0.5, gt=0.0, description="sine frequency, Hz")
    bandwidth: float = Field(2.0, gt=0.0, description="random: low-pass corner, Hz")


class SensingConfig(_Strict):
    encoder_resolution: float = Field(0.0, ge=0.0, description="rad per count (0: ideal)")
    velocity_noise: float = Field(0.0, ge=0.0, description="white noise std, rad/s")


class StopConfig(_Strict):
    max_position_error: float = Field(0.25, gt=0.0, description="m")
    max_rotation_error: float = Field(1.0, gt=0.0, description="rad")


class RunConfig(_Strict):
    """Everything a run depends on. Same config and seed → same bits."""

    robot: str = "ur5"
    urdf: str | None = None
    ee_frame: str | None = None
    trajectory: str = "circle"
    scenario: str = "nominal"
    duration: float | None = Field(None, gt=0.0, description="s (None: the trajectory's)")
    rate: float = Field(1000.0, gt=0.0, description="control rate, Hz")
    seed: int = Field(0, ge=0, lt=2**63, description="NumPy seed of every random stream")
    controller: ControllerConfig = ControllerConfig()
    plant: PlantConfig = PlantConfig()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    sensing: SensingConfig = SensingConfig()
    stop: StopConfig = StopConfig()

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    def steps(self) -> int:
        assert self.duration is not None, "resolve the config first"
        return max(1, round(self.duration * self.rate))


def scenarios_dir() -> Path:
    return Path(__file__).resolve().parents[1] / "scenarios"


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def load_scenario(name_or_path: str) -> dict[str, Any]:
    """A scenario preset as a partial config dict (its ``description`` removed)."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = scenarios_dir() / f"{name_or_path}.toml"
        if not path.exists():
            raise DarcError(
                f"unknown scenario '{name_or_path}'", f"choose one of: {', '.join(shipped_scenarios())}"
            )
    data = read_toml(path, "scenario")
    data.pop("description", None)
    try:  # validate on its own so an error names the scenario file
        RunConfig.model_validate(data)
    except ValidationError as err:
        raise DarcError(pydantic_error_line(str(path), err), "fix the scenario file") from None
    return data


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _validate(data: dict[str, Any], source: str) -> RunConfig:
    try:
        return RunConfig.model_validate(data)
    except ValidationError as err:
        raise DarcError(pydantic_error_line(source, err), "fix the value") from None


def resolve_config(
    file: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> tuple[RunConfig, Robot]:
    """Build the fully resolved :class:`RunConfig` (every default made explicit) and its robot.

    A flag that names another scenario, robot or parameter set than ``--config FILE``
    does rebases the file first: its values that are that scenario's preset or that
    robot's defaults are dropped, so the new preset and defaults apply, while the
    file's own settings stay (``--config run/config.toml -s nominal`` is nominal).
    """
    data: dict[str, Any] = {}
    source = "config"
    flags = overrides or {}
    if file is not None:
        data = read_toml(Path(file), "config")
        source = str(file)
        _validate(data, source)
        data = _rebase(data, flags)
    data = _merge(data, flags)
    _validate(data, source)  # catch typos before the scenario hides them
    scenario = data.get("scenario", RunConfig.model_fields["scenario"].default)
    data = _merge(load_scenario(scenario), data)
    cfg = _validate(data, source)
    if cfg.urdf is not None:  # a path that still means the same file from another folder
        cfg = cfg.model_copy(update={"urdf": str(Path(cfg.urdf).expanduser().resolve())})
    robot = load_robot(cfg.robot, urdf=cfg.urdf, ee_frame=cfg.ee_frame)
    return _fill_defaults(cfg, robot), robot


#: the settings that decide which scenario preset, robot defaults and duration a config starts from
_CONTEXT = ("robot", "urdf", "ee_frame", "scenario", "trajectory")
_ROBOT = ("robot", "urdf", "ee_frame")


def _rebase(data: dict[str, Any], flags: dict[str, Any]) -> dict[str, Any]:
    """``data`` without the values its own scenario, robot and trajectory gave it, if ``flags`` change one.

    The baseline is the config that the file's robot, scenario and trajectory resolve to
    alone: whatever in ``data`` equals it came from there (or agrees with it) and
    follows the new ones; the rest is the file's own and stays. The file's trajectory
    itself follows a new scenario when it was its old scenario's (or the default); a
    new ``robot`` without ``urdf`` drops the file's URDF and EE frame.
    """
    defaults = RunConfig().model_dump(mode="json")
    old = _merge(defaults, data)
    new = _merge(old, flags)
    new_robot = "robot" in flags and "urdf" not in flags and (old["urdf"] is not None or flags["robot"] != old["robot"])
    if new_robot:
        new |= {"urdf": None, "ee_frame": flags.get("ee_frame")}
    if all(new[k] == old[k] for k in _CONTEXT) and new["controller"]["parameters"] == old["controller"]["parameters"]:
        return data
    context: dict[str, Any] = {k: old[k] for k in (*_ROBOT, "scenario") if old[k] is not None}
    context["controller"] = {"parameters": old["controller"]["parameters"]}
    try:
        own_trajectory = load_scenario(old["scenario"]).get("trajectory", defaults["trajectory"])
        baseline, _ = resolve_config(None, context | {"trajectory": old["trajectory"]})
    except DarcError:  # the file's own robot, scenario or trajectory is gone: nothing to tell apart
        return data
    rebased = _without(data, baseline.model_dump(mode="json", exclude_none=True))
    rebased |= {k: data[k] for k in (*_ROBOT, "scenario") if k in data}  # the context is not a default
    if old["trajectory"] != own_trajectory:
        rebased["trajectory"] = old["trajectory"]
    if new_robot:
        rebased = {k: v for k, v in rebased.items() if k not in ("urdf", "ee_frame")}
    if "parameters" in data.get("controller", {}):
        rebased.setdefault("controller", {})["parameters"] = data["controller"]["parameters"]
    return rebased


def _without(data: dict[str, Any], layer: dict[str, Any]) -> dict[str, Any]:
    """``data`` minus every value that equals the same key's value in ``layer`` (nested)."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(layer.get(key), dict):
            out[key] = _without(value, layer[key])
        elif key not in layer or not _same(value, layer[key]):
            out[key] = value
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _robot_layer(spec: Any, parameters: str, friction_scale: float) -> dict[str, Any]:
    """What the robot TOML contributes to a config: gains, parameter bounds, plant friction."""
    gains = spec.controller
    bounds = _parameter_bounds(spec, parameters)
    names = ("K", "Lambda", "epsilon", "delta_d", "ct_Kp", "ct_Kd")
    controller: dict[str, Any] = {name: _tuple(getattr(gains, name)) for name in names}
    controller |= {"k_e": float(gains.k_e), "gamma": bounds["gamma"], "theta_min": bounds["min"],
                   "theta_max": bounds["max"], "theta_nominal": bounds["nominal"]}
    plant = {"viscous": _tuple(np.array(spec.friction.viscous) * friction_scale),
             "coulomb": _tuple(np.array(spec.friction.coulomb) * friction_scale)}
    return {"controller": controller, "plant": plant}


def _fill_defaults(cfg: RunConfig, robot: Robot) -> RunConfig:
    from darc_cli.trajectories import load_trajectory_spec  # stage after config

    spec = robot.spec
    c = cfg.controller
    layer = _robot_layer(spec, c.parameters, cfg.plant.friction_scale)
    ctrl = c.model_copy(update={k: v if getattr(c, k) is None else getattr(c, k)
                                for k, v in layer["controller"].items()})
    _check_bounds(ctrl, len(layer["controller"]["theta_min"]))
    payload = cfg.plant.payload
    mass = payload.mass
    if mass is None:
        mass = (payload.mass_fraction or 0.0) * spec.payload_limit
    if mass > spec.payload_limit + 1e-12:
        raise DarcError(
            f"payload mass {mass:g} kg is above {robot.name}'s rated payload {spec.payload_limit:g} kg",
            "lower plant.payload.mass (or mass_fraction ≤ 1)",
        )
    plant = cfg.plant.model_copy(
        update={
            "payload": payload.model_copy(update={"mass": float(mass), "mass_fraction": None}),
            "viscous": cfg.plant.viscous or layer["plant"]["viscous"],
            "coulomb": cfg.plant.coulomb or layer["plant"]["coulomb"],
        }
    )
    duration = cfg.duration
    if duration is None:
        from darc_cli.trajectories import build_trajectory

        traj = build_trajectory(load_trajectory_spec(cfg.trajectory), np.zeros(3), np.eye(3))
        duration = float(traj.duration)
    _check_rate(cfg.rate, plant.substeps, duration)
    _check_memory(duration, cfg.rate, len(ctrl.theta_min or ()))
    load_trajectory_spec(cfg.trajectory)  # unknown/malformed specs fail here, before anything runs
    return cfg.model_copy(update={"controller": ctrl, "plant": plant, "duration": duration})


#: doubles held per control step: reference (≈ 50 + 6 per θ), trace (≈ 100 + 2 per θ), plant and gains
_DOUBLES_PER_STEP, _DOUBLES_PER_THETA = 170, 8


def _check_memory(duration: float, rate: float, n_theta: int) -> None:
    """Refuse a run whose preallocated arrays would not fit in half of this machine's memory."""
    import os

    need = duration * rate * (_DOUBLES_PER_STEP + _DOUBLES_PER_THETA * n_theta) * 8.0
    try:
        have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return
    if need > 0.5 * have:
        raise DarcError(
            f"a {duration:g} s run at {rate:g} Hz needs ≈ {need / 2**30:.1f} GiB of arrays, more than half of "
            f"this machine's {have / 2**30:.0f} GiB",
            "shorten --duration or lower --rate",
        )


def _tuple(values: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in values)


def _parameter_bounds(spec: Any, parameter_set: str) -> dict[str, tuple[float, ...]]:
    parts = []
    if "payload" in parameter_set:
        parts.append(spec.payload)
    if "friction" in parameter_set:
        parts.append(spec.friction_parameters)
    keys = ("nominal", "min", "max", "gamma")
    return {key: tuple(float(x) for part in parts for x in getattr(part, key)) for key in keys}


def _check_bounds(c: ControllerConfig, n_theta: int) -> None:
    lo, hi, nom, gamma = (np.array(x) for x in (c.theta_min, c.theta_max, c.theta_nominal, c.gamma))
    if {lo.size, hi.size, nom.size, gamma.size} != {n_theta}:
        raise DarcError(
            f"controller.theta_min/theta_max/theta_nominal/gamma have sizes {lo.size}/{hi.size}/{nom.size}/"
            f"{gamma.size}, but parameter set '{c.parameters}' has {n_theta} parameters",
            "give one value per parameter of the set (or leave them out for the robot's defaults)",
        )
    if np.any(lo > hi):
        i = int(np.flatnonzero(lo > hi)[0])
        raise DarcError(f"theta_min[{i}] = {lo[i]:g} > theta_max[{i}] = {hi[i]:g}", "swap or fix the bounds")
    if np.any((nom < lo) | (nom > hi)):
        i = int(np.flatnonzero((nom < lo) | (nom > hi))[0])
        raise DarcError(
            f"theta_nominal[{i}] = {nom[i]:g} is outside [{lo[i]:g}, {hi[i]:g}]",
            "θ̂(0) must lie inside the projection bounds",
        )


def _check_rate(rate: float, substeps: int, duration: float) -> None:
    """Sim time runs on a whole-nanosecond grid (it is the MCAP log time), substeps included."""
    period_ns = 1e9 / rate
    if abs(period_ns - round(period_ns)) > 1e-6 or round(period_ns) < 1000:
        raise DarcError(
            f"control rate {rate:g} Hz has a period of {period_ns:.3f} ns, not a whole number of nanoseconds ≥ 1 µs",
            "choose a rate such as 1000, 500, 2000 or 250 Hz",
        )
    if round(period_ns) % substeps:
        raise DarcError(
            f"plant.substeps = {substeps} does not divide the {round(period_ns)} ns control period of {rate:g} Hz",
            "choose substeps that divide it (e.g. 1, 2, 4, 5, 8, 10)",
        )
    if duration * rate < 2:
        raise DarcError(f"duration {duration:g} s is less than two control periods", "run longer")


def dump_toml(data: dict[str, Any]) -> str:
    """TOML for a nested dict of scalars, strings and lists (what :class:`RunConfig` dumps to)."""
    lines: list[str] = []

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(float(v)) if isinstance(v, float) else str(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    def table(prefix: str, d: dict[str, Any]) -> None:
        scalars = {k: v for k, v in d.items() if v is not None and not isinstance(v, dict)}
        tables = {k: v for k, v in d.items() if isinstance(v, dict)}
        if prefix and scalars:
            lines.append(f"\n[{prefix}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in tables.items():
            table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    return "\n".join(lines).lstrip() + "\n"
