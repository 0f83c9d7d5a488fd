"""Where a URDF's mesh URIs point: one resolution for the up-front mesh check (:mod:`darc_cli.robot`)
and the writer process that embeds the meshes (:mod:`darc_cli.recorders.foxglove_view`), which imports
this module alone rather than the robot loader (pinocchio, pydantic: ≈ 0.6 s of CPU per writer)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["resolve_mesh"]


def resolve_mesh(filename: str, urdf: Path, package_dirs: tuple[Path, ...]) -> Path | None:
    """The file a URDF mesh URI names: ``package://`` in the package folders, ``file://`` or a plain path
    (relative to the URDF's folder); ``None`` when there is no such file."""
    if filename.startswith("package://"):
        rest = filename.removeprefix("package://")
        hits = [Path(d) / rest for d in package_dirs if (Path(d) / rest).is_file()]
        return hits[0] if hits else None
    path = Path(filename.removeprefix("file://"))
    path = path if path.is_absolute() else urdf.parent / path
    try:
        return path if path.is_file() else None
    except OSError:  # a folder on the way that cannot be searched
        return None
