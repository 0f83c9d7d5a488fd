"""Run configuration: one validated object (docs/design.md §5, first stage).

Resolution order, later wins: field defaults ← robot TOML (gains, bounds,
friction) ← scenario preset (``scenarios/<name>.toml``) ← ``--config FILE`` ←
CLI flags. :func:`resolve_config` returns a :class:`RunConfig` with every
value explicit; written back with :func:`dump_toml` it reproduces the run.
Its ``[darc]`` table (:class:`Provenance`) records which keys the user gave:
only a config darc wrote has one, and only its other keys (inherited from the
defaults, robot or scenario) follow a new scenario, robot or parameter set.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from darc_cli.control.registry import BUILTINS, PluginError, lookup, plain_params, resolve_params
from darc_cli.errors import DarcError
from darc_cli.gains import GAIN_NAMES, Gains
from darc_cli.limits import check_memory
from darc_cli.outputs import input_file
from darc_cli.robot import Robot, RobotSpec, load_robot, shipped_robot_names
from darc_cli.schema import Bool, Int, Num, Str, StrictModel, Vec3, Vec6, check_depth, pydantic_error_line, read_toml
from darc_cli.taskspace import ParameterSet

__all__ = [
    "CONTROLLERS",
    "ControllerConfig",
    "DisturbanceConfig",
    "DisturbanceSource",
    "ElasticityConfig",
    "MujocoConfig",
    "PayloadConfig",
    "PlantConfig",
    "PluginRecord",
    "Provenance",
    "RunConfig",
    "SensingConfig",
    "StopConfig",
    "dump_toml",
    "load_scenario",
    "resolve_config",
    "scenarios_dir",
    "shipped_scenarios",
]

#: darc's built-in controllers (docs/design.md §3, docs/controllers.md); plugins add theirs
CONTROLLERS: tuple[str, ...] = tuple(BUILTINS)


class PluginRecord(StrictModel):
    """What ran when ``controller.kind`` is a plugin: written by darc into config.toml and summary.json."""

    name: Str
    origin: Str
    version: Str
    source_sha256: Str


class _Choice(StrictModel):
    """Which controller and which θ it adapts: the first keys of ``[controller]``."""

    kind: Str = Field("darc", description="a built-in, an installed plugin, module:Class or path/law.py:Class")
    parameters: ParameterSet = Field("payload+friction", description="adapted set θ (§2)")


# _Choice after Gains in the bases puts its keys first in a config.toml (pydantic orders the fields of
# the bases last-to-first); the text, and so a campaign's run keys, stay as they always were.
class ControllerConfig(Gains, _Choice):
    """Controller choice and gains (docs/design.md §3). Unset gains come from the robot TOML."""

    gamma: tuple[Num, ...] | None = Field(None, description="Γ diagonal, one per θ")
    theta_min: tuple[Num, ...] | None = Field(None, description="θ lower bounds, one per θ (projection box)")
    theta_max: tuple[Num, ...] | None = Field(None, description="θ upper bounds, one per θ (projection box)")
    theta_nominal: tuple[Num, ...] | None = Field(None, description="θ̂(0), inside the bounds")
    gravity_compensation: Bool = Field(True, description="PD adds nominal G_x (industrial practice)")
    params: dict[Str, Any] = Field(default_factory=dict, description="a plugin's own parameters "
                                   "([controller.params], checked against its Params model)")
    plugin: PluginRecord | None = Field(None, description="set by darc: the plugin that ran (name, origin, "
                                        "version, source hash)")

    @property
    def name(self) -> str:
        """What tables call the controller: a built-in's or entry point's name, a plugin class's own name."""
        return self.plugin.name if self.plugin is not None else self.kind

    @field_validator("gamma")
    @classmethod
    def _gamma(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and min(v) < 0:
            raise ValueError(f"Γ must be ≥ 0, a diagonal positive semi-definite gain (got {list(v)})")
        return v


class PayloadConfig(StrictModel):
    """The true load on the EE (controller does not know it): EE frame, SI."""

    mass: Num | None = Field(None, ge=0.0, description="kg")
    mass_fraction: Num | None = Field(None, ge=0.0, description="mass as a fraction of the rated payload")
    com: Vec3 = (0.0, 0.0, 0.05)
    inertia: Vec6 = Field((0.0,) * 6, description="about the COM: Ixx Iyy Izz Ixy Ixz Iyz")
    pick_time: Num | None = Field(None, ge=0.0, description="attached at this time (None: from start)")
    place_time: Num | None = Field(None, gt=0.0, description="removed at this time (None: never)")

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


class MujocoConfig(StrictModel):
    """Settings of the MuJoCo plant engine (docs/design.md §9)."""

    coulomb: Literal["frictionloss", "tanh"] = Field(
        "frictionloss", description="Coulomb friction: MuJoCo's constraint-based dry friction, or the "
        "Pinocchio plant's f_c tanh(q̇/v_s) at every RK4 stage (for cross-checking)")


class ElasticityConfig(StrictModel):
    """Joint elasticity of the truth (docs/design.md §9): each joint a motor inertia (the robot's armature)
    and the link, coupled by a spring–damper. Unset stiffness and damping come from the robot TOML."""

    enabled: Bool = False
    stiffness: Vec6 | None = Field(None, description="N·m/rad per joint")
    damping: Vec6 | None = Field(None, description="N·m·s/rad per joint")
    encoder: Literal["link", "motor"] = Field("link", description="which side the encoders measure")

    @field_validator("stiffness", "damping")
    @classmethod
    def _physical(cls, v: Vec6 | None, info: Any) -> Vec6 | None:
        if v is not None and info.field_name == "stiffness" and min(v) <= 0:
            raise ValueError(f"must be > 0 per joint: a joint spring cannot be negative or absent (got {list(v)})")
        if v is not None and min(v) < 0:
            raise ValueError(f"must be ≥ 0: negative damping adds energy (got {list(v)})")
        return v


class PlantConfig(StrictModel):
    """The simulated truth (docs/design.md §4, §9)."""

    engine: Literal["pinocchio", "mujoco"] = Field("pinocchio", description="physics engine of the truth plant")
    mujoco: MujocoConfig = MujocoConfig()
    actuation_delay: Num = Field(0.0, ge=0.0, description="s, a whole number of control periods (0: none)")
    actuator_lag: Vec6 = Field((0.0,) * 6, description="first-order torque time constant per joint, s (0: none)")
    elasticity: ElasticityConfig = ElasticityConfig()

    payload: PayloadConfig = PayloadConfig()
    link_scale: Vec6 = Field((1.0,) * 6, description="scale on each link's inertial parameters")
    friction_scale: Num = Field(1.0, ge=0.0, description="× the robot's default plant friction")
    viscous: Vec6 | None = None
    coulomb: Vec6 | None = None
    coulomb_v_s: Num | None = Field(
        None, gt=0.0, description="rad/s, the plant's Coulomb smoothing tanh(q̇/v_s) (None: the robot's v_s, "
        "the regressor's: docs/design.md §8)")
    substeps: Int = Field(1, ge=1, le=100, description="RK4 steps per control period")
    initial_offset: Vec6 = Field((0.0,) * 6, description="q(0) − q_d(0), rad: start off the reference")
    saturation: Bool = True

    @field_validator("actuator_lag")
    @classmethod
    def _lag(cls, v: Vec6) -> Vec6:
        if min(v) < 0:
            raise ValueError(f"time constants must be ≥ 0 (got {list(v)})")
        return v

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


class DisturbanceSource(StrictModel):
    """One EE wrench source of Eq. 1's d(t), world frame (N, N·m), sampled at the control rate."""

    kind: Literal["none", "constant", "step", "sine", "impulse", "random"] = "none"
    wrench: Vec6 = Field((0.0,) * 6, description="amplitude (random: standard deviation)")
    start: Num = Field(0.0, ge=0.0, description="s")
    duration: Num | None = Field(None, gt=0.0, description="step/impulse length, s (None: to the end)")
    frequency: Num = Field(0.5, gt=0.0, description="sine frequency, Hz")
    bandwidth: Num = Field(2.0, gt=0.0, description="random: low-pass corner, Hz")


class DisturbanceConfig(DisturbanceSource):
    """External EE wrench d(t) of Eq. 1: the source given by ``kind`` plus every one in ``sources``, summed."""

    sources: tuple[DisturbanceSource, ...] = Field((), description="more wrench sources, added to kind's")


class SensingConfig(StrictModel):
    encoder_resolution: Num = Field(0.0, ge=0.0, description="rad per count (0: ideal)")
    velocity_noise: Num = Field(0.0, ge=0.0, description="white noise std, rad/s")
    velocity_cutoff: Num = Field(
        0.0, ge=0.0, description="Hz; > 0: q̇ measured as the first-order-filtered finite difference of the "
        "quantized encoder (below Nyquist), instead of the true q̇ plus noise")


class StopConfig(StrictModel):
    max_position_error: Num = Field(0.25, gt=0.0, description="m")
    max_rotation_error: Num = Field(1.0, gt=0.0, description="rad")


class Provenance(StrictModel):
    """The ``[darc]`` table of a config darc resolved: it says darc wrote it, and which keys the user gave."""

    written_by: Str = "darc"
    given: tuple[Str, ...] = Field((), description="dotted keys set by the user's config file or flags; every "
                                   "other key was resolved from the defaults, the robot or the scenario")


class RunConfig(StrictModel):
    """Everything a run depends on. Same config and seed → same bits."""

    robot: Str = "ur5"
    urdf: Str | None = None
    ee_frame: Str | None = None
    trajectory: Str = "circle"
    scenario: Str = "nominal"
    duration: Num | None = Field(None, gt=0.0, description="s (None: the trajectory's)")
    rate: Num = Field(1000.0, gt=0.0, description="control rate, Hz")
    seed: Int = Field(0, ge=0, lt=2**63, description="NumPy seed of every random stream")
    controller: ControllerConfig = ControllerConfig()
    plant: PlantConfig = PlantConfig()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    sensing: SensingConfig = SensingConfig()
    stop: StopConfig = StopConfig()
    darc: Provenance | None = Field(None, description="set by resolve_config; written last, as [darc]")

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
    if not name_or_path.strip():
        raise DarcError("empty scenario name", f"choose one of: {', '.join(shipped_scenarios())}")
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = scenarios_dir() / f"{name_or_path}.toml"
        if not path.exists():
            raise DarcError(
                f"unknown scenario '{name_or_path}'", f"choose one of: {', '.join(shipped_scenarios())}"
            )
    data = read_toml(path, "scenario")
    check_not_other_kind(data, str(path), "scenario")
    data.pop("description", None)
    if "darc" in data:
        raise DarcError(f"{path}: a scenario has no darc table (darc writes one into the configs it resolves)",
                        "remove it")
    _validate(data, str(path), "fix the scenario file")  # on its own, so an error names the scenario file
    return data


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _validate(data: dict[str, Any], source: str, fix: str = "fix the value",
              flags: dict[str, str] | None = None) -> RunConfig:
    check_depth(data, source)  # a dict handed to the library is walked recursively below
    _check_names(data, source, flags or {})
    try:
        return RunConfig.model_validate(data)
    except ValidationError as err:
        raise DarcError(pydantic_error_line(source, err, flags), fix) from None


#: how a run names each other kind of file: the key of a config dict, the flag of `darc simulate`
_OTHER_KINDS = {"scenario": "--scenario", "robot": "--robot", "trajectory": "--trajectory"}


def _kind_of(data: dict[str, Any]) -> str | None:
    """Which other kind of darc file ``data`` reads as, when its top-level keys are not a config's:
    a scenario (a config plus its ``description``), a trajectory spec (``kind``), a robot TOML."""
    unknown = set(data) - set(RunConfig.model_fields)
    if not unknown:
        return None
    if unknown == {"description"}:
        return "scenario"
    if "kind" in unknown:
        return "trajectory"
    if unknown <= set(RobotSpec.model_fields):
        return "robot"
    return None


def _call(kind: str, what: str | None = None) -> str:
    """The call (and the flag) that name the file or name ``what`` (``None``: its path) as a ``kind``."""
    import json
    import shlex

    value, arg = ("PATH", "PATH") if what is None else (json.dumps(what), shlex.quote(what))
    return f'prepare({{"{kind}": {value}}}) (in the CLI: {_OTHER_KINDS[kind]} {arg})'


def check_config_file(path: Path) -> None:
    """A scenario, robot or trajectory file (or a shipped name) given where a run config is expected:
    one line naming the call that takes it."""
    text = str(path)
    if path.suffix == ".csv":
        raise DarcError(f"{text} is a waypoints CSV (a trajectory), not a run config", f"name it as the trajectory: "
                        f"{_call('trajectory', text)}")
    if path.suffix != ".toml" and not path.exists():
        from darc_cli.trajectories import trajectories_dir

        shipped = {"scenario": shipped_scenarios(), "robot": shipped_robot_names(),
                   "trajectory": sorted(p.stem for p in trajectories_dir().glob("*.toml"))}
        for kind, names in shipped.items():
            if text in names:
                raise DarcError(f"'{text}' is a shipped {kind} name, not a run config file",
                                f"name it as the {kind}: {_call(kind, text)}")


def check_not_other_kind(data: dict[str, Any], source: str, role: str = "run config") -> None:
    """``data`` (a file's or a dict's) is not a scenario, robot or trajectory file given as a ``role``."""
    kind = _kind_of(data)
    if kind is None or (role == "scenario" and kind == "scenario"):
        return
    keys = ", ".join(sorted(set(data) - set(RunConfig.model_fields))[:3])
    if source == "config":  # a dict handed to prepare / simulate / resolve_config
        fix = f"a config dict holds run settings; name the {kind} file instead: {_call(kind)}"
        if kind == "scenario":
            fix += ", or drop 'description' to use its settings as overrides"
        raise DarcError(f"the config dict has the keys of a {kind} file ({keys}), not of a {role}", fix)
    raise DarcError(f"{source} is a {kind} file ({keys}), not a {role}",
                    f"name it as the {kind}: {_call(kind, source)}")


#: keys that name something to load; an empty one is a missing name, not a name
_NAMES = {"robot": "robot name", "scenario": "scenario name", "trajectory": "trajectory name", "urdf": "URDF path",
          "ee_frame": "EE frame name", "controller.kind": "controller name",
          "controller.parameters": "parameter set name"}


def _check_names(data: dict[str, Any], source: str, flags: dict[str, str]) -> None:
    for key, what in _NAMES.items():
        head, _, tail = key.partition(".")
        value = data.get(head)
        if tail:
            value = value.get(tail) if isinstance(value, dict) else None
        if isinstance(value, str) and not value.strip():
            where = f"{flags[key]} ''" if key in flags else f"{source}: key '{key}'"
            choices = {"robot": "a robot name or robot TOML path (see `darc robots`)",
                       "scenario": f"one of: {', '.join(shipped_scenarios())}",
                       "controller.kind": f"one of: {', '.join(CONTROLLERS)}",
                       "controller.parameters": "payload, friction or payload+friction",
                       "trajectory": "a trajectory name or spec path (see `darc trajectories`)",
                       "urdf": "the path of a .urdf file", "ee_frame": "the end-effector frame's name"}
            raise DarcError(f"empty {what} ({where})", f"give {choices[key]}")


def _leaves(data: dict[str, Any], prefix: str = "") -> set[str]:
    """Dotted keys of every set value of a nested config dict (the ``[darc]`` table excluded)."""
    out: set[str] = set()
    for key, value in data.items():
        if not prefix and key == "darc":
            continue
        if isinstance(value, dict):
            out |= _leaves(value, f"{prefix}{key}.")
        elif value is not None:
            out.add(prefix + key)
    return out


def _with_given(cfg: RunConfig, given: set[str]) -> RunConfig:
    """``cfg`` with its ``[darc]`` table: the keys the user gave that the resolved config holds."""
    if "plant.payload.mass_fraction" in given:  # resolved into plant.payload.mass
        given = given | {"plant.payload.mass"}
    held = _leaves(cfg.model_dump(mode="json", exclude_none=True))
    return cfg.model_copy(update={"darc": Provenance(given=tuple(sorted(given & held)))})


def resolve_config(
    file: str | Path | None = None, overrides: dict[str, Any] | None = None,
    *, flag_names: dict[str, str] | None = None,
) -> tuple[RunConfig, Robot]:
    """Build the fully resolved :class:`RunConfig` (every default made explicit) and its robot.

    Every key of a hand-made ``--config FILE`` and every flag is the user's and wins. A
    config that darc wrote (it has a ``[darc]`` table) is rebased when a flag names another
    scenario, robot, trajectory or parameter set than it does: its keys the user did not give
    that still hold what its own scenario and robot resolve to are dropped, so the new
    preset and defaults apply (``--config run/config.toml -s nominal`` is nominal).
    ``flag_names`` maps dotted keys to the CLI flags that set them, for error messages.
    """
    data: dict[str, Any] = {}
    source = "config"
    flags = dict(overrides or {})
    names = flag_names or {}
    if file is not None:
        if not str(file).strip():
            raise DarcError("empty config path (--config '')", "give the path of a config TOML")
        check_config_file(Path(file))
        data = read_toml(Path(file), "config")
        source = str(file)
        check_not_other_kind(data, source)
        _validate(data, source)
    elif "darc" in flags:  # a resolved config handed back whole (a RunConfig): its provenance holds
        data, flags = flags, {}
    if not names:  # a dict from Python (the CLI's flags are always config keys)
        check_not_other_kind(flags, "config")
    _validate(flags, "config", flags=names)  # on their own, so an error names the flag
    darc_wrote = "darc" in data
    file_keys, flag_keys = _leaves(data), _leaves(flags)
    given = set((data.get("darc") or {}).get("given", ())) if darc_wrote else file_keys
    data, given = _rebase(data, flags, given, darc_wrote)
    given |= flag_keys
    data = _merge(data, flags)
    _validate(data, source)  # catch typos before the scenario hides them
    scenario = data.get("scenario", RunConfig.model_fields["scenario"].default)
    preset = load_scenario(scenario)
    from_scenario = "trajectory" in preset and "trajectory" not in data
    data = _merge(preset, data)
    cfg = _validate(data, source)
    if cfg.urdf is not None:  # a path that still means the same file from another folder
        urdf = input_file(cfg.urdf, "URDF", "check the path in --urdf or the config's urdf")
        cfg = cfg.model_copy(update={"urdf": str(urdf.resolve())})
    words = _Words(source, names, flag_keys, file_keys - flag_keys)
    robot = load_robot(cfg.robot, urdf=cfg.urdf, ee_frame=cfg.ee_frame, ee_key=words("ee_frame"))
    if from_scenario:  # the scenario's path follows the robot; one the user named is theirs
        cfg = cfg.model_copy(update={"trajectory": scenario_trajectory(scenario, cfg.trajectory, robot.name,
                                                                        cfg.controller.parameters)})
    return _with_given(_fill_defaults(cfg, robot, words), given), robot


def scenario_trajectory(scenario: str, trajectory: str, robot: str, parameters: str = "payload+friction") -> str:
    """The path a scenario that names ``trajectory`` runs on ``robot``: that one when it is meant for
    the robot, else the robot's own variant (``excite-ur5`` on ur10 is ``excite-ur10``); refused in
    one line, naming how to design the variant, when there is none."""
    from darc_cli.trajectories import designed_for, load_trajectory_spec, robot_variant, variant_name

    try:
        followed = robot_variant(trajectory, robot)
    except DarcError:  # the scenario's trajectory itself is broken: reported where it is loaded
        return trajectory
    if followed is not None:
        return followed
    spec = load_trajectory_spec(trajectory)
    own = designed_for(spec)
    made_for = f", designed for {own}," if own is not None else ", not meant for it,"
    name = Path(variant_name(trajectory, spec, robot)).stem
    raise DarcError(
        f"scenario '{scenario}' runs trajectory '{spec.name}'{made_for} and {robot} has no variant '{name}'",
        f"design one with `darc trajectories design -r {robot} -p {parameters} -o {name}.toml` "
        f"and run with -t {name}.toml")


class _Words:
    """How the user set a key: ``--rate`` for a flag, ``C.toml: rate`` for their file, else ``rate``."""

    def __init__(self, source: str, names: dict[str, str], flags: set[str], file: set[str]) -> None:
        self.source, self.names, self.flags, self.file = source, names, flags, file

    def __call__(self, key: str) -> str:
        if key in self.flags and key in self.names:
            return self.names[key]
        if key in self.file and self.source != "config":
            return f"{self.source}: {key}"
        return key

    def value(self, key: str, value: Any) -> str:
        """``--rate 3000`` or ``C.toml: rate = 3000``."""
        shown = f"{value:g}" if isinstance(value, float) else str(value)
        return f"{self(key)} {shown}" if key in self.flags and key in self.names else f"{self(key)} = {shown}"


#: the settings that decide which scenario preset, robot defaults and duration a config starts from
_CONTEXT = ("robot", "urdf", "ee_frame", "scenario", "trajectory")
_ROBOT = ("robot", "urdf", "ee_frame")


def _rebase(data: dict[str, Any], flags: dict[str, Any], given: set[str],
            darc_wrote: bool) -> tuple[dict[str, Any], set[str]]:
    """``data`` (and the keys the user gave) ready for the new context that ``flags`` name, if any.

    A new ``robot`` without ``urdf`` drops the file's URDF and EE frame. Only a config darc
    wrote loses more: its keys that are not in ``given`` and still equal what the file's own
    robot, scenario, trajectory and parameter set resolve to were inherited from there, and
    follow the new ones; a key the user gave, or changed since, stays. A hand-made file is
    the user's throughout.
    """
    data = {k: v for k, v in data.items() if k != "darc"}  # written anew from what this resolution gives
    defaults = RunConfig().model_dump(mode="json")
    old = _merge(defaults, data)
    new = _merge(old, flags)
    new_robot = "robot" in flags and "urdf" not in flags and (old["urdf"] is not None or flags["robot"] != old["robot"])
    if new_robot:
        new |= {"urdf": None, "ee_frame": flags.get("ee_frame")}
    if all(new[k] == old[k] for k in _CONTEXT) and new["controller"]["parameters"] == old["controller"]["parameters"]:
        return data, given
    if new_robot:
        data = {k: v for k, v in data.items() if k not in ("urdf", "ee_frame")}
        given = given - {"urdf", "ee_frame"}
    if not darc_wrote:
        return data, given
    context: dict[str, Any] = {k: old[k] for k in (*_ROBOT, "scenario") if old[k] is not None}
    context["controller"] = {"parameters": old["controller"]["parameters"]}
    try:
        own_trajectory = load_scenario(old["scenario"]).get("trajectory", defaults["trajectory"])
        baseline, _ = resolve_config(None, context | {"trajectory": old["trajectory"]})
        if "trajectory" in load_scenario(old["scenario"]):  # as it followed the file's robot
            robot = load_robot(baseline.robot, urdf=baseline.urdf, ee_frame=baseline.ee_frame)
            own_trajectory = scenario_trajectory(old["scenario"], own_trajectory, robot.name,
                                                 baseline.controller.parameters)
    except DarcError:  # the file's own robot, scenario or trajectory is gone: nothing to tell apart
        return data, given
    layer = baseline.model_dump(mode="json", exclude_none=True)
    rebased = _without(data, layer, given)
    rebased |= {k: data[k] for k in (*_ROBOT, "scenario") if k in data}  # the context is not a default
    if "trajectory" in data and ("trajectory" in given or old["trajectory"] != own_trajectory):
        rebased["trajectory"] = old["trajectory"]
    # what stays and was not given differs from what darc resolved: the user changed it since
    return rebased, given | (_leaves(rebased) - set(_CONTEXT) - {"controller.parameters"})


def _without(data: dict[str, Any], layer: dict[str, Any], keep: set[str], prefix: str = "") -> dict[str, Any]:
    """``data`` minus every value (not in ``keep``) that equals the same key's value in ``layer`` (nested)."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(layer.get(key), dict):
            out[key] = _without(value, layer[key], keep, f"{prefix}{key}.")
        elif prefix + key in keep or key not in layer or not _same(value, layer[key]):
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
    controller: dict[str, Any] = {name: _tuple(getattr(gains, name)) for name in GAIN_NAMES}
    controller |= {"k_e": float(gains.k_e), "gamma": bounds["gamma"], "theta_min": bounds["min"],
                   "theta_max": bounds["max"], "theta_nominal": bounds["nominal"]}
    with np.errstate(over="ignore"):  # an overflow is refused by the caller, in one line
        plant = {"viscous": _tuple(np.array(spec.friction.viscous) * friction_scale),
                 "coulomb": _tuple(np.array(spec.friction.coulomb) * friction_scale)}
    return {"controller": controller, "plant": plant}


def _resolve_law(ctrl: ControllerConfig, robot: Robot, said: _Words) -> ControllerConfig:
    """The law ``controller.kind`` names, loaded now (a plugin that cannot be is refused before the run),
    its parameters filled from its per-robot defaults, a plugin's record kept (docs/controllers.md)."""
    kind = ctrl.kind.strip()
    where, colon, attr = kind.rpartition(":")
    if colon and (where.endswith(".py") or "/" in where):  # a file: the same file from any folder or worker
        kind = f"{Path(where).expanduser().resolve()}:{attr}"
    try:
        info = lookup(kind)
    except PluginError:
        raise
    except DarcError as err:  # a name that is no controller: say where the user wrote it
        raise DarcError(f"{said('controller.kind')}: {err}") from None
    params = resolve_params(info, robot, dict(ctrl.params), said.source)
    update: dict[str, Any] = {"kind": kind, "params": plain_params(params)}
    update["plugin"] = None if info.builtin else PluginRecord(**info.record())
    return ctrl.model_copy(update=update)


def _fill_defaults(cfg: RunConfig, robot: Robot, words: _Words | None = None) -> RunConfig:
    from darc_cli.trajectories import load_trajectory_spec  # stage after config

    said = words or _Words("config", {}, set(), set())
    _check_rate_range(cfg.rate, said)  # before anything divides by it
    spec = robot.spec
    c = cfg.controller
    layer = _robot_layer(spec, c.parameters, cfg.plant.friction_scale)
    if not np.all(np.isfinite(layer["plant"]["viscous"] + layer["plant"]["coulomb"])):
        raise DarcError(f"{said.value('plant.friction_scale', cfg.plant.friction_scale)} makes {robot.name}'s joint "
                        "friction overflow to inf", "use a smaller friction scale")
    ctrl = c.model_copy(update={k: v if getattr(c, k) is None else getattr(c, k)
                                for k, v in layer["controller"].items()})
    _check_bounds(ctrl, len(layer["controller"]["theta_min"]), said)
    ctrl = _resolve_law(ctrl, robot, said)
    payload = cfg.plant.payload
    mass = payload.mass
    if mass is None:
        mass = (payload.mass_fraction or 0.0) * spec.payload_limit
    if not mass <= spec.payload_limit + 1e-12:  # inf (a huge fraction) included
        key = "plant.payload.mass" if payload.mass is not None else "plant.payload.mass_fraction"
        raise DarcError(
            f"payload mass {mass:g} kg ({said.value(key, getattr(payload, key.rsplit('.', 1)[1]))}) is above "
            f"{robot.name}'s rated payload {spec.payload_limit:g} kg",
            "lower plant.payload.mass (or mass_fraction ≤ 1)",
        )
    _check_finite_plant(cfg, robot, float(mass), said)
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
    _check_rate(cfg.rate, plant.substeps, duration, said)
    plant = _check_unmodelled(cfg, plant, spec, said, duration)
    # what a run holds whole is checked where it is held: simulate(keep_trace=True), the reference
    load_trajectory_spec(cfg.trajectory)  # unknown/malformed specs fail here, before anything runs
    out = cfg.model_copy(update={"controller": ctrl, "plant": plant, "duration": duration})
    try:  # what resolving computed is held to the rules of what a file may say (nothing is written as inf)
        RunConfig.model_validate(out.model_dump())
    except ValidationError as err:
        raise DarcError(pydantic_error_line("the resolved config", err), "check the values it came from") from None
    return out


def _check_finite_plant(cfg: RunConfig, robot: Robot, mass: float, said: _Words) -> None:
    """The plant's true inertial parameters (links × link_scale, the payload's m, m·c, I + m‖c‖²) are finite."""
    with np.errstate(over="ignore", invalid="ignore"):
        links = np.array([robot.model.inertias[j].toDynamicParameters() for j in range(1, robot.model.njoints)])
        scaled = links * np.array(cfg.plant.link_scale)[: len(links), None]
        if not np.all(np.isfinite(scaled)):
            i = int(np.flatnonzero(~np.all(np.isfinite(scaled), axis=1))[0])
            raise DarcError(f"{said('plant.link_scale')}[{i}] = {cfg.plant.link_scale[i]:g} makes link {i + 1}'s "
                            "inertial parameters overflow to inf", "use link scales near 1")
        com = np.array(cfg.plant.payload.com)
        payload = np.array([mass, *(mass * com), mass * float(com @ com) + max(cfg.plant.payload.inertia)])
        if not np.all(np.isfinite(payload)):
            raise DarcError(f"a payload of {mass:g} kg with its centre of mass at {com.tolist()} m has inertial "
                            "parameters that overflow to inf", "put plant.payload.com within reach of the flange")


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


def _check_bounds(c: ControllerConfig, n_theta: int, said: _Words) -> None:
    keys = ("controller.theta_min", "controller.theta_max", "controller.theta_nominal", "controller.gamma")
    mine = [k for k in keys if said(k) != k]  # which of them the user's file set, to name it
    where = f"{said(mine[0]).partition(': ')[0]}: " if mine else ""
    lo, hi, nom, gamma = (np.array(x) for x in (c.theta_min, c.theta_max, c.theta_nominal, c.gamma))
    if {lo.size, hi.size, nom.size, gamma.size} != {n_theta}:
        raise DarcError(
            f"{where}controller.theta_min/theta_max/theta_nominal/gamma have sizes {lo.size}/{hi.size}/{nom.size}/"
            f"{gamma.size}, but parameter set '{c.parameters}' has {n_theta} parameters",
            "give one value per parameter of the set (or leave them out for the robot's defaults)",
        )
    if np.any(lo > hi):
        i = int(np.flatnonzero(lo > hi)[0])
        raise DarcError(f"{where}theta_min[{i}] = {lo[i]:g} > theta_max[{i}] = {hi[i]:g}", "swap or fix the bounds")
    if np.any((nom < lo) | (nom > hi)):
        i = int(np.flatnonzero((nom < lo) | (nom > hi))[0])
        raise DarcError(
            f"{where}theta_nominal[{i}] = {nom[i]:g} is outside [{lo[i]:g}, {hi[i]:g}]",
            "θ̂(0) must lie inside the projection bounds",
        )


def _check_rate_range(rate: float, said: _Words) -> None:
    if not 1.0 <= rate <= 1e6:
        raise DarcError(f"{said.value('rate', rate)} Hz is outside the control rates 1 Hz … 1 MHz (a period of 1 s "
                        "down to 1 µs)", "choose a rate such as 1000, 500, 2000 or 250 Hz")


def _check_rate(rate: float, substeps: int, duration: float, said: _Words) -> None:
    """Sim time runs on a whole-nanosecond grid (it is the MCAP log time), substeps included."""
    _check_rate_range(rate, said)
    period_ns = 1e9 / rate
    if abs(period_ns - round(period_ns)) > 1e-6 or round(period_ns) < 1000:
        raise DarcError(
            f"{said.value('rate', rate)} Hz has a period of {period_ns:.3f} ns, not a whole number of "
            "nanoseconds ≥ 1 µs",
            "choose a rate such as 1000, 500, 2000 or 250 Hz",
        )
    if round(period_ns) % substeps:
        raise DarcError(
            f"{said.value('plant.substeps', substeps)} does not divide the {round(period_ns)} ns control period of "
            f"{rate:g} Hz",
            "choose substeps that divide it (e.g. 1, 2, 4, 5, 8, 10)",
        )
    if duration * rate < 2:
        raise DarcError(f"{said.value('duration', duration)} s is less than two control periods", "run longer")
    if not duration * 1e9 < 2**63:  # the MCAP log time, and every step count, would overflow
        raise DarcError(f"{said.value('duration', duration)} s is beyond darc's clock (sim time counts int64 "
                        f"nanoseconds: at most {2**63 / 1e9:.3g} s)", "run shorter")


#: bytes the actuator chain holds per control period of actuation delay (one 6-vector in a queue, measured)
DELAY_BYTES_PER_PERIOD = 176


def _check_unmodelled(cfg: RunConfig, plant: PlantConfig, spec: Any, said: _Words, duration: float) -> PlantConfig:
    """The unmodelled-dynamics settings that depend on the rate or the robot (docs/design.md §9);
    fills the joint elasticity from the robot TOML when the config leaves it unset."""
    periods = plant.actuation_delay * cfg.rate
    check_memory(periods * DELAY_BYTES_PER_PERIOD,
                 f"{said.value('plant.actuation_delay', plant.actuation_delay)} s is a queue of {periods:.3g} torque "
                 f"commands at {cfg.rate:g} Hz, which",
                 "shorten the delay (an actuation delay is a few control periods, milliseconds)")
    if plant.actuation_delay >= duration:  # its queue would be as long as the run, and no command would arrive
        raise DarcError(f"{said.value('plant.actuation_delay', plant.actuation_delay)} s is not shorter than the "
                        f"{duration:g} s run: no command would reach the plant",
                        "shorten the delay (an actuation delay is a few control periods, milliseconds)")
    if abs(periods - round(periods)) > 1e-6:
        raise DarcError(f"{said.value('plant.actuation_delay', plant.actuation_delay)} s is {periods:.4g} control "
                        f"periods of {cfg.dt * 1e3:g} ms, not a whole number",
                        f"use a multiple of {cfg.dt:g} s (e.g. {round(periods) * cfg.dt:g})")
    if cfg.sensing.velocity_cutoff >= 0.5 * cfg.rate:
        raise DarcError(f"{said.value('sensing.velocity_cutoff', cfg.sensing.velocity_cutoff)} Hz is not below the "
                        f"Nyquist frequency {0.5 * cfg.rate:g} Hz of the {cfg.rate:g} Hz control rate",
                        "lower the cut-off (0 turns the estimator off)")
    el = plant.elasticity
    if not el.enabled:
        return plant
    given = getattr(spec, "elasticity", None)
    stiffness = el.stiffness or (given.stiffness if given is not None else None)
    damping = el.damping or (given.damping if given is not None else None)
    if stiffness is None or damping is None:
        raise DarcError(f"plant.elasticity is on but robot '{spec.name}' gives no joint stiffness/damping",
                        "set plant.elasticity.stiffness and damping, or add [elasticity] to the robot TOML")
    if min(spec.armature) <= 0:
        raise DarcError(f"plant.elasticity needs a motor inertia per joint, but robot '{spec.name}' has armature "
                        f"{list(spec.armature)}", "give every joint an armature > 0 in the robot TOML")
    if plant.engine != "pinocchio":
        raise DarcError("plant.elasticity is simulated by the pinocchio engine only",
                        "use plant.engine = \"pinocchio\" (--plant pinocchio) or turn elasticity off")
    return plant.model_copy(update={"elasticity": el.model_copy(
        update={"stiffness": _tuple(stiffness), "damping": _tuple(damping)})})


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
        if isinstance(v, dict):  # an inline table (e.g. one of disturbance.sources)
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items() if x is not None) + " }"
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
