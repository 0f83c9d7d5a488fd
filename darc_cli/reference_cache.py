"""The references' disk cache (docs/design.md §3): where it is, what an entry's key holds, and its pruning.

A reference is a pure function of the robot, the trajectory spec and the files it reads, the rate and
length, the parameter set, darc's code and the libraries and CPU kernels that compute it: the key
hashes all of them, so a cached entry is only ever read where it would be computed to the same bits.
That includes which implementation computes it (the compiled loops agree with the Python ones to a few
ulps, not bit for bit), and for the compiled one the module's own file.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import cache
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.bits import platform_bits
from darc_cli.robot import Robot
from darc_cli.trajectories import TrajectorySpec, trajectories_dir
from darc_cli.version import __version__

__all__ = ["CACHE_ENV", "CACHE_MAX_BYTES", "PRUNE_EVERY_BYTES", "cache_dir", "cache_key", "code_hash",
           "implementation", "prune", "spec_file_hash"]


#: ``DARC_CACHE_DIR=PATH`` moves the disk cache, ``DARC_CACHE_DIR=off`` turns it off
CACHE_ENV = "DARC_CACHE_DIR"
#: the disk cache keeps the most recently used entries up to this size
CACHE_MAX_BYTES = 2 * 2**30
#: a reference being written prunes the cache on its first block and then once per this many bytes
#: saved, so the cache may exceed :data:`CACHE_MAX_BYTES` by this much per reference being written
PRUNE_EVERY_BYTES = 64 * 2**20


def cache_dir() -> Path | None:
    """Where references are cached on disk (``logs/.cache`` unless ``DARC_CACHE_DIR`` says), None when off."""
    where = os.environ.get(CACHE_ENV)
    if where is not None and where.strip().lower() in ("off", "0", "none", ""):
        return None
    return Path(where).expanduser() if where else Path(__file__).resolve().parents[1] / "logs" / ".cache"


@cache
def code_hash() -> str:
    """The source of every module a reference depends on: a code change invalidates the cache.

    Every file of the trajectories package counts (sorted, each with its name), so a new
    module there is covered without listing it.
    """
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    package = sorted((here / "trajectories").glob("*.py"))
    for path in [here / "reference.py", here / "reference_loops.py", *package, here / "taskspace.py",
                 here / "robot.py"]:
        digest.update(path.relative_to(here).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def implementation() -> str:
    """Which code computes a reference started now: ``"python"``, or ``"native:"`` and the hash of the
    compiled module's file (a rebuilt module may compute other last bits), as the stream picks it."""
    ext = native.module()
    return "python" if ext is None else f"native:{_module_hash(ext.__file__)}"


@cache
def _module_hash(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def prune(folder: Path, keep: Path) -> None:
    """Drop the least recently used entries beyond :data:`CACHE_MAX_BYTES` (never ``keep``, a file or a
    reference's folder of blocks).

    One walk of the cache (``os.walk``: a cache at its size holds hundreds of entries, and a
    ``pathlib`` glob over them costs ≈ 40 ms); writers call it every :data:`PRUNE_EVERY_BYTES`.
    """
    entries = []
    for root, _, files in os.walk(folder):
        for name in files:
            if not name.endswith(".npz"):
                continue
            path = os.path.join(root, name)
            try:
                st = os.stat(path)
            except OSError:
                continue
            entries.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in entries)
    keep_dir = os.path.join(os.fspath(keep), "")
    for _, size, path in sorted(entries):
        if total <= CACHE_MAX_BYTES:
            break
        if path != os.fspath(keep) and not path.startswith(keep_dir):
            Path(path).unlink(missing_ok=True)
            total -= size


def cache_key(robot: Robot, trajectory: str, spec: TrajectorySpec, scale: float, rate: float, steps: int,
         parameter_set: str) -> str:
    payload = {
        "darc": __version__,
        "code": code_hash(),
        "platform": platform_bits(),
        "numpy": np.__version__,
        "scipy": scipy_version(),
        "pinocchio": pin.__version__,
        "implementation": implementation(),
        "urdf": hashlib.sha256(robot.urdf_path.read_bytes()).hexdigest(),
        "robot": robot.spec.model_dump(mode="json"),
        "trajectory": spec.model_dump(mode="json"),
        "trajectory_files": spec_file_hash(trajectory, getattr(spec, "file", None)),
        "scale": scale,
        "rate": rate,
        "steps": steps,
        "parameters": parameter_set,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def spec_file_hash(trajectory: str, waypoint_file: str | None = None) -> str:
    """Hash the files a spec reads (a CSV it points at may change without the spec changing)."""
    digest = hashlib.sha256()

    def add(path: Path) -> None:
        # only regular files: a folder or a FIFO named *.csv beside the spec is not data (and could block)
        if path.is_file():
            try:
                digest.update(path.read_bytes())
            except OSError:  # unreadable: not what this spec reads (the spec's own reads would have failed)
                digest.update(b"unreadable:" + str(path).encode())

    if waypoint_file is not None:  # may live outside the spec's folder
        add(Path(waypoint_file))
    for candidate in (Path(trajectory), trajectories_dir() / f"{trajectory}.toml"):
        if candidate.is_file():
            add(candidate)
            for csv in sorted(candidate.parent.glob("*.csv")):
                add(csv)
            break
    return digest.hexdigest()


def scipy_version() -> str:
    try:
        return metadata.version("scipy")
    except metadata.PackageNotFoundError:
        return "not installed"
