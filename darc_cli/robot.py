"""Robot library: one TOML per robot in ``robots/``, loaded into Pinocchio (docs/design.md §5).

A :class:`Robot` holds the *nominal* model: the URDF as published, with no
payload and no friction. The controller keeps this model; the plant builds its
own truth from a copy (Drake's habit: the controller owns its model of the
robot, separate from the simulated plant).
"""

from __future__ import annotations

import difflib
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import pinocchio as pin
from pydantic import Field, ValidationError, field_validator, model_validator

from darc_cli.errors import DarcError
from darc_cli.gains import RobotGains
from darc_cli.mesh_files import resolve_mesh
from darc_cli.outputs import input_file
from darc_cli.schema import Num, Str, StrictModel, pydantic_error_line, read_toml

if TYPE_CHECKING:  # taskspace imports this module
    from darc_cli.taskspace import TaskSpaceModel

__all__ = [
    "ElasticitySpec",
    "FrictionSpec",
    "ParameterBounds",
    "Robot",
    "RobotSpec",
    "check_start",
    "example_robot_data_share",
    "load_robot",
    "load_robot_spec",
    "robots_dir",
    "shipped_robot_names",
]

DOF = 6
SIX = 6

Vector6 = list[Num]


def robots_dir() -> Path:
    """The project's ``robots/`` folder (next to the ``darc_cli`` package)."""
    return Path(__file__).resolve().parents[1] / "robots"


def _six(v: list[float], positive: bool = False) -> list[float]:
    """Six values (the error line names the key; the message says only what is wrong)."""
    if len(v) != SIX:
        raise ValueError(f"needs {SIX} values, got {len(v)}")
    if positive and min(v) <= 0:
        raise ValueError(f"must be positive: every entry > 0 (got {v})")
    return v


class ParameterBounds(StrictModel):
    """Nominal value, bounds and adaptation gain of one adapted parameter set (§2, §3)."""

    nominal: list[Num]
    min: list[Num]
    max: list[Num]
    gamma: list[Num] = Field(description="adaptation gain Γ (diagonal)")

    @model_validator(mode="after")
    def _consistent(self) -> ParameterBounds:
        sizes = {len(self.nominal), len(self.min), len(self.max), len(self.gamma)}
        if len(sizes) != 1:
            raise ValueError(f"nominal/min/max/gamma need one value per parameter, got sizes {len(self.nominal)}/"
                             f"{len(self.min)}/{len(self.max)}/{len(self.gamma)}")
        for i, (lo, hi, nom, g) in enumerate(zip(self.min, self.max, self.nominal, self.gamma, strict=True)):
            if lo > hi:
                raise ValueError(f"min[{i}] = {lo:g} > max[{i}] = {hi:g}")
            if not lo <= nom <= hi:
                raise ValueError(f"nominal[{i}] = {nom:g} is outside [{lo:g}, {hi:g}]")
            if g < 0:
                raise ValueError(f"gamma[{i}] = {g:g}: Γ must be ≥ 0 (a diagonal positive semi-definite gain)")
        return self


class FrictionSpec(StrictModel):
    """Joint friction τ_f = f_v q̇ + f_c tanh(q̇ / v_s) (docs/design.md §2, §4)."""

    viscous: Vector6 = Field(description="N·m·s/rad")
    coulomb: Vector6 = Field(description="N·m")
    v_s: Num = Field(0.01, gt=0.0, description="Coulomb smoothing velocity, rad/s")

    @field_validator("viscous", "coulomb")
    @classmethod
    def _dissipative(cls, v: list[float]) -> list[float]:
        if min(_six(v)) < 0:
            raise ValueError(f"must be ≥ 0: negative friction adds energy (got {v})")
        return v


class ElasticitySpec(StrictModel):
    """Joint elasticity of the drive (spring–damper between motor and link, docs/design.md §9)."""

    stiffness: Vector6 = Field(description="N·m/rad per joint")
    damping: Vector6 = Field(description="N·m·s/rad per joint")
    source: Str = Field("", description="where the values come from, or why they are estimates")

    @field_validator("stiffness", "damping")
    @classmethod
    def _nonneg6(cls, v: list[float], info) -> list[float]:  # type: ignore[no-untyped-def]
        _six(v, positive=info.field_name == "stiffness")
        if min(v) < 0:
            raise ValueError(f"must be ≥ 0: negative damping adds energy (got {v})")
        return v


class RobotSpec(StrictModel):
    """Schema of ``robots/<name>.toml``."""

    name: Str = Field(min_length=1)
    description: Str = ""
    source: Literal["example-robot-data", "project", "path"] = Field(
        description="where the URDF comes from"
    )
    urdf: Str = Field(min_length=1, description="URDF path: relative to the source's folder, or absolute")
    ee_frame: Str = Field(min_length=1)
    home: Vector6 = Field(description="home configuration, rad")
    payload_limit: Num = Field(gt=0.0, description="rated payload, kg")
    armature: Vector6 = Field(
        default_factory=lambda: [0.0] * SIX,
        description="reflected rotor inertia G²·J_m per joint, kg·m² (Pinocchio's model.armature)",
    )
    singular_threshold: Num = Field(1e-2, gt=0.0, description="σ_min(J) below this is singular")
    limit_margin: Num = Field(0.05, ge=0.0, description="joint-limit margin, rad")
    controller: RobotGains
    payload: ParameterBounds
    friction_parameters: ParameterBounds
    friction: FrictionSpec = Field(description="default plant friction (the truth)")
    elasticity: ElasticitySpec | None = Field(None, description="joint stiffness/damping for plant.elasticity")

    @field_validator("home")
    @classmethod
    def _home6(cls, v: list[float]) -> list[float]:
        return _six(v)

    @field_validator("armature")
    @classmethod
    def _armature6(cls, v: list[float]) -> list[float]:
        if min(_six(v)) < 0:
            raise ValueError(f"must be ≥ 0: a rotor inertia is not negative (got {v})")
        return v

    @model_validator(mode="after")
    def _set_sizes(self) -> RobotSpec:
        """θ of the payload is Pinocchio's 10 inertial parameters; θ of friction is f_v and f_c of 6 joints."""
        for name, bounds, size in (("payload", self.payload, 10), ("friction_parameters", self.friction_parameters,
                                                                   2 * SIX)):
            if len(bounds.nominal) != size:
                raise ValueError(f"{name} needs {size} values per row (got {len(bounds.nominal)})")
        return self


def shipped_robot_names() -> list[str]:
    """Names of the robots in ``robots/``, sorted."""
    return sorted(p.stem for p in robots_dir().glob("*.toml"))


def load_robot_spec(name_or_path: str) -> tuple[RobotSpec, Path]:
    """Load and validate a robot TOML by shipped name or path; returns (spec, its folder)."""
    path = _spec_path(name_or_path)
    data = read_toml(path, "robot")
    try:
        spec = RobotSpec.model_validate(data)
    except ValidationError as err:
        raise DarcError(pydantic_error_line(str(path), err), "fix the robot TOML") from None
    return spec, path.resolve().parent


def _spec_path(name_or_path: str) -> Path:
    """The robot TOML a shipped name or a path names (DarcError if there is none)."""
    if not name_or_path.strip():
        raise DarcError("empty robot name", f"choose one of: {', '.join(shipped_robot_names())}, or pass a robot "
                        "TOML path")
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        path = candidate
    else:
        path = robots_dir() / f"{name_or_path}.toml"
        if not path.exists():
            known = ", ".join(shipped_robot_names())
            raise DarcError(
                f"unknown robot '{name_or_path}'",
                f"choose one of: {known}, or pass a robot TOML path or --urdf PATH --ee-frame NAME",
            )
    return path


def example_robot_data_share() -> Path:
    """The installed ``share`` folder that holds ``example-robot-data/robots``.

    example-robot-data 6.x ships data only, inside its wheel's ``cmeel.prefix``;
    the distribution's file list says where, so no path is hard-coded.
    ROS-style environment variables are honoured for a source install.
    """
    roots: list[Path] = []
    try:
        dist = metadata.distribution("example-robot-data")
        roots.append(Path(str(dist.locate_file("cmeel.prefix/share"))))
    except metadata.PackageNotFoundError:
        pass
    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        for entry in os.environ.get(var, "").split(os.pathsep):
            if entry:
                roots += [Path(entry), Path(entry) / "share"]
    for root in roots:
        if (root / "example-robot-data" / "robots").is_dir():
            return root
    raise DarcError(
        "example-robot-data is not installed (needed for the UR robots)",
        "run `pip install example-robot-data`",
    )


@dataclass(frozen=True)
class Robot:
    """A validated 6-DOF robot: nominal Pinocchio model, EE frame, home pose, defaults."""

    name: str
    spec: RobotSpec
    urdf_path: Path
    package_dirs: tuple[Path, ...]
    model: pin.Model
    ee_frame_id: int
    q_home: np.ndarray

    @property
    def ee_frame(self) -> str:
        return self.spec.ee_frame

    @property
    def total_mass(self) -> float:
        return float(sum(inertia.mass for inertia in self.model.inertias))

    @property
    def q_min(self) -> np.ndarray:
        return np.asarray(self.model.lowerPositionLimit)

    @property
    def q_max(self) -> np.ndarray:
        return np.asarray(self.model.upperPositionLimit)

    @property
    def v_max(self) -> np.ndarray:
        return np.asarray(self.model.velocityLimit)

    @property
    def tau_max(self) -> np.ndarray:
        return np.asarray(self.model.effortLimit)


def _resolve_urdf(spec: RobotSpec, spec_dir: Path) -> tuple[Path, tuple[Path, ...]]:
    urdf = Path(spec.urdf)
    if spec.source == "example-robot-data":
        share = example_robot_data_share()
        path = urdf if urdf.is_absolute() else share / "example-robot-data" / "robots" / urdf
        return path, (share,)
    path = urdf if urdf.is_absolute() else spec_dir / urdf
    return path, (path.parent, spec_dir)


def build_model(urdf_path: Path) -> pin.Model:
    """Pinocchio model from a URDF, or a one-line error naming what is wrong."""
    if urdf_path.is_dir():
        raise DarcError(f"URDF {urdf_path} is a directory", "give the path of a .urdf file")
    input_file(urdf_path, "URDF", "check the path in --urdf or the robot TOML")
    _check_inertials(urdf_path)
    model, failure, printed = _parse_quietly(urdf_path)
    said = _urdfdom_errors(printed)
    if model is None:
        # urdfdom's own words say what is wrong; Pinocchio's only that something is
        reason = "; ".join(said[:2]) if said else " ".join(str(failure).split())[:160]
        raise DarcError(f"URDF {urdf_path} could not be parsed ({reason})", "fix or replace the URDF")
    if said:  # urdfdom skipped what it could not read (a bad number becomes 0) and carried on
        raise DarcError(f"URDF {urdf_path} has parts urdfdom could not read ({'; '.join(said[:2])})",
                        "fix those elements of the URDF")
    return model


def _parse_quietly(urdf_path: Path) -> tuple[pin.Model | None, Exception | None, str]:
    """Parse with urdfdom's own messages (C++, written to fd 2) caught, so darc's one line is the only one."""
    model, failure = None, None
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all: nothing to keep clean
        saved = -1
    with tempfile.TemporaryFile() as sink:
        if saved >= 0:
            os.dup2(sink.fileno(), 2)
        try:
            model = pin.buildModelFromUrdf(str(urdf_path))
        except (RuntimeError, ValueError) as err:
            failure = err
        finally:
            if saved >= 0:
                os.dup2(saved, 2)
                os.close(saved)
        sink.seek(0)
        printed = sink.read().decode(errors="replace")
    return model, failure, printed


def _urdfdom_errors(printed: str) -> list[str]:
    """urdfdom's ``Error:`` messages without their C++ source locations."""
    found = re.findall(r"Error:\s+(.*?)\s+at line \d+ in \S+?\.(?:cpp|hpp|h)", printed, re.S)
    return [" ".join(m.split()) for m in found]


def _check_inertials(urdf_path: Path) -> None:
    """Every link's mass finite and ≥ 0, its inertia finite and positive semi-definite (urdfdom turns a NaN
    mass into 0 with a message, and takes a negative one)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, UnicodeError, ValueError):
        raw = urdf_path.read_bytes()
        try:
            raw.decode("utf-8")
        except UnicodeDecodeError as err:  # and no XML declaration naming another encoding
            raise DarcError(f"URDF {urdf_path} is not UTF-8 text (byte 0x{raw[err.start]:02x} at offset "
                            f"{err.start})", "save it as UTF-8") from None
        return  # not XML: Pinocchio's parser says so
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        name = link.get("name", "?")
        where = f"URDF {urdf_path.name}: link '{name}'"
        mass_el = inertial.find("mass")
        mass = _number(mass_el.get("value", "0") if mass_el is not None else "0", f"{where} mass")
        if not math.isfinite(mass) or mass < 0:
            raise DarcError(f"{where} has mass {mass:g} kg", "a mass is a finite number ≥ 0 kg")
        el = inertial.find("inertia")
        keys = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
        ixx, iyy, izz, ixy, ixz, iyz = (_number(el.get(k, "0") if el is not None else "0", f"{where} inertia {k}")
                                        for k in keys)
        values = (ixx, iyy, izz, ixy, ixz, iyz)
        if not all(math.isfinite(v) for v in values):
            bad = keys[[math.isfinite(v) for v in values].index(False)]
            raise DarcError(f"{where} has inertia {bad} = {values[keys.index(bad)]:g}",
                            "every inertia entry is a finite number (kg·m²)")
        moments = np.linalg.eigvalsh(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
        if moments[0] < -1e-9 * max(1.0, float(np.abs(moments).max())):
            raise DarcError(f"{where} has an inertia that is not positive semi-definite (principal moments "
                            f"{np.round(moments, 9).tolist()} kg·m²)", "fix ixx..iyz of that link")


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise DarcError(f"{what} is '{text}', not a number", "fix the URDF") from None


def _check_dof(model: pin.Model, urdf_path: Path) -> None:
    if model.nv != DOF or model.nq != DOF:
        kinds = ", ".join(f"{model.names[i]}:{model.joints[i].shortname().removeprefix('JointModel')}"
                          for i in range(1, model.njoints))
        has = (f"{model.nv} actuated DOF" if model.nq == model.nv
               else f"{model.nq} coordinates (nq) and {model.nv} velocities (nv)")
        raise DarcError(
            f"{urdf_path.name} has {has} ({kinds}); darc's task-space control needs exactly 6 (a square 6×6"
            " Jacobian): a fixed-base arm with 6 revolute/prismatic joints, nq = nv = 6",
            "fix the joints in the URDF (mimic/fixed joints are fine; no continuous, floating or planar joints)"
            " or pick a 6-DOF robot",
        )


def _check_limits(model: pin.Model, urdf_path: Path) -> None:
    """Each joint's limits: lower < upper, and effort and velocity limits > 0 (else the joint cannot move)."""
    for j in range(1, model.njoints):
        iq, iv, name = model.joints[j].idx_q, model.joints[j].idx_v, model.names[j]
        lo, hi = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
        if not lo < hi:
            raise DarcError(f"URDF {urdf_path.name}: joint {name} has lower limit {lo:g} ≥ upper limit {hi:g}",
                            "fix its <limit lower upper>")
        for what, value, unit in (("effort", model.effortLimit[iv], "N·m or N"), ("velocity", model.velocityLimit[iv],
                                                                                  "rad/s or m/s")):
            if not value > 0:
                raise DarcError(f"URDF {urdf_path.name}: joint {name} has {what} limit {value:g} {unit}: it cannot "
                                "move", f"give it a positive <limit {what}>")


@dataclass(frozen=True)
class _FrameWords:
    """How the user named the EE frame: ``said`` quotes it (``--ee-frame X`` or the robot TOML's key),
    ``fix`` is how to name another one."""

    said: str
    fix: str


def _frame_words(ee_frame: str, toml: Path | None, key: str = "--ee-frame") -> _FrameWords:
    """The user's words for the frame: ``key`` (the flag, or a config file's ``ee_frame``) as typed, or the
    robot TOML's ``ee_frame`` key when the frame is that file's own."""
    if toml is not None:
        return _FrameWords(f"{toml}: ee_frame '{ee_frame}'", f"set ee_frame in {toml.name} to")
    if key.startswith("-"):
        return _FrameWords(f"{key} {ee_frame}", f"pass {key} with")
    file, _, name = key.rpartition(": ")
    return _FrameWords(f"{key} = '{ee_frame}'", f"set {name} in {Path(file).name} to" if file else f"set {name} to")


def _ee_frame_id(model: pin.Model, ee_frame: str, urdf_path: Path, words: _FrameWords) -> int:
    """The id of the EE frame the user named, refused unless it exists once and all the joints move it
    in all six directions somewhere (both robot routes: --urdf and a robot TOML)."""
    names = list(dict.fromkeys(f.name for f in model.frames if f.name != "universe"))
    if not ee_frame.strip():
        raise DarcError(f"empty EE frame name ({words.said.rstrip()})", f"{words.fix} one of: {', '.join(names)}")
    matches = [i for i, f in enumerate(model.frames) if f.name == ee_frame]
    if not matches:
        close = difflib.get_close_matches(ee_frame, names, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise DarcError(f"{words.said}: {urdf_path.name} has no frame '{ee_frame}'{hint}",
                        f"{words.fix} one of: {', '.join(names)}")
    if len(matches) > 1:
        kinds = ", ".join(f"{str(model.frames[i].type).rsplit('.', 1)[-1].lower()} '{ee_frame}' on joint "
                          f"{model.names[model.frames[i].parentJoint]}" for i in matches)
        raise DarcError(f"{words.said}: {urdf_path.name}: EE frame name '{ee_frame}' matches {len(matches)} frames "
                        f"({kinds})", "rename the link or the joint in the URDF so the EE frame is unambiguous")
    _check_ee_frame(model, matches[0], urdf_path, words)
    return matches[0]


def _moving_frames(model: pin.Model) -> list[str]:
    """Body frames every joint moves: the candidates for an EE frame."""
    return list(dict.fromkeys(f.name for f in model.frames if f.type == pin.FrameType.BODY
                              and len(model.supports[f.parentJoint]) - 1 == model.nv))


#: an EE Jacobian whose σ_min stays below this at every sampled configuration has lost a direction for good
RANK_TOL = 1e-9


def _check_ee_frame(model: pin.Model, fid: int, urdf_path: Path, words: _FrameWords) -> None:
    """Task-space control needs J (6×6) invertible: every joint must move the frame, and in six directions."""
    from darc_cli.taskspace import TaskSpaceModel  # later stage, imported lazily

    frame = model.frames[fid]
    moved_by = len(model.supports[frame.parentJoint]) - 1  # supports[j]: the joints from the universe to j
    candidates = ", ".join(_moving_frames(model)) or "none: check the URDF's joints"
    if moved_by < model.nv:
        where = ("no joint moves it: it is fixed to the base" if frame.parentJoint == 0
                 else f"it is attached to joint {model.names[frame.parentJoint]}")
        raise DarcError(f"{words.said}: the frame moves with {moved_by} of the robot's {model.nv} joints ({where}), "
                        "so the task-space Jacobian is singular everywhere",
                        f"{words.fix} a frame after the last joint: {candidates}")
    ts = TaskSpaceModel(model, fid)
    lo, hi = np.maximum(model.lowerPositionLimit, -np.pi), np.minimum(model.upperPositionLimit, np.pi)
    samples = np.random.default_rng(0).uniform(0.0, 1.0, (32, model.nq))
    best = max(ts.singularity(q).sigma_min for q in [0.5 * (lo + hi), *(lo + (hi - lo) * samples)])
    if not best > RANK_TOL:
        raise DarcError(f"{words.said}: the frame's Jacobian in {urdf_path.name} is rank-deficient at every "
                        f"configuration tried (largest σ_min(J) {best:.2g}): its {model.nv} joints cannot move it "
                        "in all six directions (two joint axes on one line?)",
                        f"{words.fix} another frame, or fix the URDF's joint axes")


def _check_home(robot: Robot) -> None:
    from darc_cli.taskspace import TaskSpaceModel  # later stage, imported lazily

    q = robot.q_home
    margin = robot.spec.limit_margin
    outside = np.flatnonzero((q < robot.q_min + margin) | (q > robot.q_max - margin))
    if outside.size:
        i = int(outside[0])
        raise DarcError(
            f"robot '{robot.name}': home q[{i}] = {q[i]:.4f} rad is outside the joint limits"
            f" [{robot.q_min[i]:.4f}, {robot.q_max[i]:.4f}] (margin {margin} rad)",
            "choose a home pose inside the limits",
        )
    _check_mass_matrix(robot.model, q, f"robot '{robot.name}'")
    sigma = TaskSpaceModel(robot).singularity(q).sigma_min
    if sigma < robot.spec.singular_threshold:
        raise DarcError(
            f"robot '{robot.name}': home pose is singular (σ_min(J) = {sigma:.2e} <"
            f" {robot.spec.singular_threshold})",
            "choose a home pose away from singularities",
        )


def _check_mass_matrix(model: pin.Model, q: np.ndarray, where: str) -> None:
    """M(q) (armature included) must be positive definite: a joint that moves no inertia has no dynamics."""
    M = pin.crba(model, model.createData(), q)
    M = 0.5 * (M + M.T)
    moments = np.linalg.eigvalsh(M)
    if not np.all(np.isfinite(M)) or moments[0] <= 1e-12 * max(1.0, float(moments[-1])):
        j = int(np.argmin(np.diag(M)))
        raise DarcError(f"{where}: the joint-space mass matrix is singular (smallest eigenvalue {moments[0]:.3g}; "
                        f"joint {model.names[j + 1]} moves {M[j, j]:.3g} kg·m²)",
                        "give the links after that joint mass and inertia (or the joint armature)")


def check_start(robot: Robot, q_d0: np.ndarray, offset: np.ndarray) -> None:
    """The plant's start ``q(0) = q_d(0) + plant.initial_offset`` lies inside the joint limits."""
    q = np.asarray(q_d0, dtype=float) + np.asarray(offset, dtype=float)
    outside = np.flatnonzero(~np.isfinite(q) | (q < robot.q_min) | (q > robot.q_max))
    if outside.size:
        i = int(outside[0])
        raise DarcError(
            f"plant.initial_offset[{i}] = {offset[i]:g} rad puts the start q(0)[{i}] = {q[i]:.4f} rad outside "
            f"joint {robot.model.names[i + 1]}'s limits [{robot.q_min[i]:.4f}, {robot.q_max[i]:.4f}] "
            f"(q_d(0)[{i}] = {q_d0[i]:.4f} rad)",
            "use a smaller plant.initial_offset",
        )


def _user_spec(urdf_path: Path, ee_frame: str, model: pin.Model) -> RobotSpec:
    """Defaults for a user's own URDF: ur5's, scaled to this robot's inertia at its generated home.

    ``K`` (N·s/m, N·m·s/rad) is scaled per block by the mean diagonal of ``M_x``,
    translational and rotational rows apart, so ``K / M_x`` (the loop's bandwidth) is
    the UR5's, then lowered if needed so the joint-space feedback ``M⁻¹ Jᵀ K J`` is no
    faster than the UR5's in its worst direction (light wrists without rotor inertia);
    ``k_e``, ``h²/4ε`` (through ε) and Γ follow ``K``; the plant friction keeps the
    UR5's per-joint time constants ``M_jj / f_v``. Parameter bounds and the payload
    limit are ur5's: a robot TOML (``robots/*.toml``) is the way to give real ones.
    """
    from darc_cli.taskspace import TaskSpaceModel

    ur5 = load_robot("ur5")
    template = ur5.spec
    home = _default_home(model, ee_frame)
    mine, ref = TaskSpaceModel(model, model.getFrameId(ee_frame)), TaskSpaceModel(ur5)
    gains = template.controller
    K_ur5 = np.array(gains.K)
    K = K_ur5 * _task_inertia(mine, home) / _task_inertia(ref, ur5.q_home)
    # and never a faster joint-space loop than ur5's, translation and rotation apart (light wrists
    # without rotor inertia would otherwise make the 1 kHz loop unstable)
    for block in (slice(0, 3), slice(3, 6)):
        only = np.zeros(6)
        only[block] = 1.0
        margin = _damping_rate(ref, ur5.q_home, K_ur5 * only) / _damping_rate(mine, home, K * only)
        K[block] *= min(1.0, margin)
    joint_ratio = np.diag(mine.mass_matrix(home)) / np.diag(ref.mass_matrix(ur5.q_home))
    scale = K / K_ur5  # the robust gain h²/4ε follows K through ε (the bounds, hence h, are ur5's)
    scaled = gains.model_copy(update={"K": tuple(K.tolist()), "k_e": gains.k_e * float(scale[:3].mean()),
                                      "epsilon": tuple((np.array(gains.epsilon) / scale).tolist())})
    return template.model_copy(
        update={
            "name": urdf_path.stem,
            "description": f"user URDF {urdf_path} (defaults: ur5's, gains scaled to its inertia)",
            "source": "path",
            "urdf": str(urdf_path.resolve()),
            "ee_frame": ee_frame,
            "home": home.tolist(),
            "armature": [0.0] * SIX,
            "controller": scaled,
            # the plant's default friction keeps ur5's time constants M_jj / f_v,j (a light wrist
            # with ur5's friction would be a stiff ODE for RK4 at the control rate)
            "friction": template.friction.model_copy(update={
                "viscous": (np.array(template.friction.viscous) * joint_ratio).tolist(),
                "coulomb": (np.array(template.friction.coulomb) * joint_ratio).tolist()}),
            # adaptation F_a = Y_d θ̂, θ̂̇ = Γ Y_dᵀ s acts as a gain Y_d Γ Y_dᵀ on s: it follows K too
            "payload": _scaled_gamma(template.payload, float(scale.min())),
            "friction_parameters": _scaled_gamma(template.friction_parameters, float(scale.min())),
        }
    )


def _scaled_gamma(bounds: ParameterBounds, factor: float) -> ParameterBounds:
    return bounds.model_copy(update={"gamma": [g * factor for g in bounds.gamma]})


def _damping_rate(ts: TaskSpaceModel, q: np.ndarray, K: np.ndarray) -> float:
    """Fastest rate of ``q̈ = −M⁻¹ Jᵀ K J q̇``, the feedback ``Jᵀ K s`` in joint space (1/s)."""
    J = ts.jacobian(q)
    return float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(ts.mass_matrix(q), J.T @ np.diag(K) @ J)))))


def _task_inertia(ts: TaskSpaceModel, q: np.ndarray) -> np.ndarray:
    """Mean diagonal of ``M_x`` at ``q``: the translational value ×3, the rotational ×3."""
    d = np.diag(ts.M_x(q))
    return np.repeat([d[:3].mean(), d[3:].mean()], 3)


def _user_package_dirs(urdf_path: Path) -> tuple[Path, ...]:
    """Where a user URDF's ``package://`` meshes may live: beside it, its parent, example-robot-data's share."""
    here = urdf_path.resolve().parent
    dirs = [here, here.parent]
    try:  # a ROS package layout: package://NAME/... lives in the parent of an ancestor folder named NAME
        names = set(re.findall(r"package://([^/\"']+)/", urdf_path.read_text(errors="replace")))
    except OSError:
        names = set()
    for folder in (here, *here.parents):
        if folder.name in names:
            dirs.append(folder.parent)
    try:
        dirs.append(example_robot_data_share())
    except DarcError:
        pass
    return tuple(dict.fromkeys(dirs))


def check_meshes(robot: Robot) -> None:
    """Every ``<visual>`` mesh of the robot's URDF is a file: the 3-D view draws them all, or the run is refused.

    Raised before anything runs, naming the first missing mesh URI and the URDF; the
    count says how many more are missing.
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(robot.urdf_path).getroot()
    except (ET.ParseError, OSError, UnicodeError, ValueError):
        return  # build_model has read it; anything else is the recorders' to report
    missing = [(link.get("name", "?"), mesh.get("filename", ""))
               for link in root.iter("link") for visual in link.findall("visual")
               for mesh in visual.iter("mesh")
               if resolve_mesh(mesh.get("filename", ""), robot.urdf_path, robot.package_dirs) is None]
    if not missing:
        return
    link, uri = missing[0]
    more = f" (and {len(missing) - 1} more mesh(es))" if len(missing) > 1 else ""
    where = (f"in the package folders {os.pathsep.join(map(str, robot.package_dirs))}"
             if uri.startswith("package://") else "on disk")
    raise DarcError(f"URDF {robot.urdf_path}: the mesh {uri} of link '{link}' is not {where}{more}; "
                    "the 3-D view would lack it",
                    "fix the mesh filename in the URDF, or put the mesh file where it points")


def _default_home(model: pin.Model, ee_frame: str) -> np.ndarray:
    """Best-conditioned configuration among seeded samples inside the limits (deterministic)."""
    from darc_cli.taskspace import TaskSpaceModel

    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    rng = np.random.default_rng(0)
    ts = TaskSpaceModel(model, model.getFrameId(ee_frame))
    best, best_sigma = 0.5 * (lo + hi), -1.0
    for q in [0.5 * (lo + hi), *(lo + (hi - lo) * rng.uniform(0.2, 0.8, (255, model.nq)))]:
        sigma = ts.singularity(q).sigma_min
        if sigma > best_sigma:
            best, best_sigma = q, sigma
    return np.round(best, 3)


@cache
def _load_cached(name: str, urdf: str | None, ee_frame: str | None, ee_key: str) -> Robot:
    if urdf is not None:
        if not urdf.strip():
            raise DarcError("empty URDF path (--urdf '')", "give the path of a .urdf file")
        urdf_path = Path(urdf)
        if ee_frame is None:
            raise DarcError("--urdf needs --ee-frame", "name the end-effector frame with --ee-frame NAME")
        model = build_model(urdf_path)
        _check_dof(model, urdf_path)
        _check_limits(model, urdf_path)
        fid = _ee_frame_id(model, ee_frame, urdf_path, _frame_words(ee_frame, None, ee_key))
        middle = 0.5 * (np.maximum(model.lowerPositionLimit, -np.pi) + np.minimum(model.upperPositionLimit, np.pi))
        _check_mass_matrix(model, middle, f"URDF {urdf_path.name}")  # before its defaults divide by M
        spec = _user_spec(urdf_path, ee_frame, model)
        package_dirs = _user_package_dirs(urdf_path)
    else:
        spec, spec_dir = load_robot_spec(name)
        words = _frame_words(spec.ee_frame, _spec_path(name))
        if ee_frame is not None:
            words = _frame_words(ee_frame, None, ee_key)
            spec = spec.model_copy(update={"ee_frame": ee_frame})
        urdf_path, package_dirs = _resolve_urdf(spec, spec_dir)
        model = build_model(urdf_path)
        _check_dof(model, urdf_path)
        _check_limits(model, urdf_path)
        fid = _ee_frame_id(model, spec.ee_frame, urdf_path, words)
    # Actuators are part of the nominal model: rnea/crba/aba include armature, the
    # inertial-parameter regressor does not (τ = Y_q π + armature ∘ q̈).
    model.armature = np.array(spec.armature, dtype=float)
    robot = Robot(
        name=spec.name,
        spec=spec,
        urdf_path=urdf_path.resolve(),
        package_dirs=package_dirs,
        model=model,
        ee_frame_id=fid,
        q_home=np.array(spec.home, dtype=float),
    )
    _check_home(robot)
    return robot


def load_robot(name: str = "ur5", urdf: str | Path | None = None, ee_frame: str | None = None, *,
               ee_key: str = "--ee-frame") -> Robot:
    """Load a robot by shipped name, robot-TOML path, or a user URDF with its EE frame.

    ``ee_key`` is how the user set ``ee_frame`` (the flag, or ``FILE: ee_frame`` of a config), for errors.

    Cached per arguments: the returned model is shared and must not be mutated
    (copy it, as the plant does, to change inertias).
    """
    return _load_cached(name, None if urdf is None else str(urdf), ee_frame, ee_key)
