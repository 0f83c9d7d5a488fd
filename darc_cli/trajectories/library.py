"""Finding and loading specs: shipped names, .toml and .csv paths, and per-robot variants.

A name is ``trajectories/NAME.toml``; a path is a .toml spec or a .csv of waypoints. The
``[robots.<name>]`` tables of a spec say how (and whether) it runs on each robot.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from darc_cli.errors import DarcError
from darc_cli.outputs import input_file
from darc_cli.schema import parse_toml
from darc_cli.trajectories.fields import RobotOverride
from darc_cli.trajectories.files import display_path, read_text, trajectories_dir
from darc_cli.trajectories.specs import TrajectorySpec, validate_trajectory_spec

__all__ = [
    "designed_for",
    "load_trajectory_spec",
    "meant_for",
    "robot_override",
    "robot_variant",
    "shipped_trajectories",
    "variant_name",
]


def robot_override(spec: TrajectorySpec, robot: str) -> RobotOverride:
    """The spec's ``[robots.<robot>]`` table, or the default (scale 1, not skipped)."""
    return spec.robots.get(robot, RobotOverride())


def designed_for(spec: TrajectorySpec) -> str | None:
    """The one robot a path was designed for (a ``fourier`` spec's joint path is that robot's), else None."""
    robot = getattr(spec, "robot", None)
    return robot if isinstance(robot, str) else None


def meant_for(spec: TrajectorySpec, robot: str) -> bool:
    """Whether the spec may run on ``robot``: not skipped for it, and designed for it if designed for one."""
    return robot_override(spec, robot).skip is None and designed_for(spec) in (None, robot)


def variant_name(name_or_path: str, spec: TrajectorySpec, robot: str) -> str:
    """The name ``robot``'s own variant of a robot-specific path has by convention: the spec's robot
    suffix swapped for ``robot`` (``excite-ur5`` → ``excite-ur10``), else ``-<robot>`` appended; a
    path keeps its folder and suffix."""
    base = spec.name
    own = designed_for(spec)
    if own is not None and base.endswith(f"-{own}"):
        base = base[: -len(own) - 1]
    name = f"{base}-{robot}"
    text = str(name_or_path)
    if text.endswith((".toml", ".csv")) or "/" in text or "\\" in text:
        return str(Path(text).with_name(f"{name}.toml"))
    return name


def _spec_path(name_or_path: str | Path) -> Path:
    """Resolve a shipped name or a path to an existing spec file."""
    text = str(name_or_path)
    if not text.strip():
        raise DarcError("the trajectory name is empty", "give a name (see `darc trajectories`) or a path to a spec")
    if "\0" in text:  # no file system takes it; Path would raise ValueError
        raise DarcError(f"trajectory {text!r} contains a NUL character", "give a name or a path without it")
    looks_like_path = (
        isinstance(name_or_path, Path) or text.endswith((".toml", ".csv")) or ("/" in text or "\\" in text)
    )
    if looks_like_path:
        path = Path(name_or_path)
        if path.suffix not in (".toml", ".csv"):
            raise DarcError(
                f"{text}: a trajectory file must end in .toml or .csv", "give a .toml spec or a .csv of waypoints"
            )
        if path.is_dir():
            raise DarcError(f"{text}: is a directory, not a trajectory file", "give the .toml or .csv file in it")
        if not path.exists() and os.path.lexists(path):  # a symlink loop or to nothing: say which
            input_file(path, "trajectory file")
        if not path.exists():
            raise DarcError(f"{text}: no such trajectory file", "check the path")
        return path
    path = trajectories_dir() / f"{text}.toml"
    if not path.is_file():
        names = ", ".join(p.stem for p in sorted(trajectories_dir().glob("*.toml")))
        raise DarcError(
            f"unknown trajectory '{text}'",
            f"use one of: {names}; or a path to a .toml or .csv file",
        )
    return path


def load_trajectory_spec(name_or_path: str | Path) -> TrajectorySpec:
    """A shipped spec by name (``trajectories/NAME.toml``), or a .toml/.csv file.

    A .csv file becomes a waypoints spec named after the file. In a TOML spec a
    missing ``name`` defaults to the file's stem, and a relative waypoints
    ``file`` is relative to the spec's folder.
    """
    path = _spec_path(name_or_path)
    source = display_path(path)
    if path.suffix == ".csv":
        data: dict[str, Any] = {
            "kind": "waypoints",
            "name": path.stem,
            "description": f"waypoints from {path.name}",
            "file": str(path.resolve()),
        }
        return validate_trajectory_spec(data, source)
    data = parse_toml(read_text(path, "trajectory spec", "check the path"), source,
                      invalid="{source}: invalid TOML ({err})")
    data.setdefault("name", path.stem)
    if isinstance(data.get("file"), str) and "\0" in data["file"]:
        raise DarcError(f"{source}: field 'file' contains a NUL character ({data['file']!r})", "fix the spec")
    if isinstance(data.get("file"), str) and not Path(data["file"]).is_absolute():
        data["file"] = str((path.parent / data["file"]).resolve())
    return validate_trajectory_spec(data, source)


def robot_variant(name_or_path: str, robot: str) -> str | None:
    """``name_or_path`` when the path is meant for ``robot``; else ``robot``'s own variant
    (:func:`variant_name`) when it exists and is meant for it; else None."""
    spec = load_trajectory_spec(name_or_path)
    if meant_for(spec, robot):
        return name_or_path
    candidate = variant_name(name_or_path, spec, robot)
    try:
        other = load_trajectory_spec(candidate)
    except DarcError:  # no such file (or a broken one): no variant
        return None
    return candidate if meant_for(other, robot) else None


def shipped_trajectories() -> list[TrajectorySpec]:
    """Every spec in ``trajectories/``, sorted by name."""
    specs = [load_trajectory_spec(p) for p in trajectories_dir().glob("*.toml")]
    return sorted(specs, key=lambda spec: spec.name)
