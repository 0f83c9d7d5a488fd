"""Which law a controller name means: darc's built-ins, installed plugins, or a class in a file.

``controller.kind`` (and ``--controller``) is one of (docs/controllers.md, "Plugins"):

* a built-in name (:data:`BUILTINS`);
* the name of an entry point in the group ``darc.controllers`` of an installed distribution;
* ``package.module:Class`` (importable) or ``path/to/law.py:Class`` (a file).

A plugin may not take a built-in's name. What a run used is recorded (:class:`LawInfo.record`):
name, origin, version and a hash of the law's source file, so two runs can say whether they ran
the same code.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from darc_cli.control.builtin import DARC, PD, ComputedTorque, Nonlinear
from darc_cli.control.interface import ControlLaw
from darc_cli.control.literature import ARC, DCAL, SlotineLi
from darc_cli.errors import DarcError
from darc_cli.schema import pydantic_error_line
from darc_cli.version import __version__

__all__ = ["BUILTINS", "ENTRY_POINT_GROUP", "LawInfo", "PluginError", "available", "check_plugin_names", "lookup",
           "plain_params", "resolve_params"]

ENTRY_POINT_GROUP = "darc.controllers"

#: darc's own laws, in the order tables list them
BUILTINS: dict[str, type[ControlLaw]] = {law.name: law for law in (PD, Nonlinear, ComputedTorque, DARC, SlotineLi,
                                                                   DCAL, ARC)}


class PluginError(DarcError):
    """A plugin that cannot be had: not importable, not a law, or named like a built-in."""


@dataclass(frozen=True)
class LawInfo:
    """A resolved controller: its law class and where it came from."""

    name: str
    law: type[ControlLaw]
    origin: str  # "built-in", "entry point (dist)", "module", "file"
    version: str
    source_sha256: str

    @property
    def builtin(self) -> bool:
        return self.origin == "built-in"

    def record(self) -> dict[str, str]:
        """What summary.json and config.toml keep of a plugin (``controller.plugin``)."""
        return {"name": self.name, "origin": self.origin, "version": self.version, "source_sha256": self.source_sha256}


def _source_hash(law: type) -> str:
    try:
        path = inspect.getsourcefile(law)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16] if path else "unknown"
    except (OSError, TypeError):
        return "unknown"


def _plugin_fix() -> str:
    return (f"choose one of: {', '.join(BUILTINS)}{_installed_hint()}, or give 'package.module:Class' or "
            "'path/to/law.py:Class' (see `darc controllers`)")


def _installed_hint() -> str:
    names = sorted(ep.name for ep in _entry_points())
    return f" (built-in), {', '.join(names)} (installed)" if names else ""


def _entry_points() -> tuple[importlib.metadata.EntryPoint, ...]:
    return tuple(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))


def _check_law(obj: Any, kind: str) -> type[ControlLaw]:
    if not (inspect.isclass(obj) and issubclass(obj, ControlLaw)):
        what = f"the class {obj.__name__}" if inspect.isclass(obj) else f"a {type(obj).__name__}"
        raise PluginError(f"controller '{kind}' is {what}, not a darc_cli.control.ControlLaw subclass",
                          "derive the class from darc_cli.control.ControlLaw and define compute(step, out)")
    if obj.compute is ControlLaw.compute:
        raise PluginError(f"controller '{kind}' ({obj.__name__}) does not define compute(step, out)",
                        "define compute(self, step, out) returning τ or writing out.tau (docs/controllers.md)")
    if not (inspect.isclass(obj.Params) and issubclass(obj.Params, BaseModel)):
        raise PluginError(f"controller '{kind}' has Params = {obj.Params!r}, not a pydantic model",
                        "declare its parameters as a pydantic BaseModel subclass (or leave Params out)")
    own = vars(obj).get("name") or ""
    if own in BUILTINS and obj is not BUILTINS[own]:
        raise PluginError(f"controller '{kind}' ({obj.__name__}) is named '{own}', a built-in's name",
                          "give the class another name = '...'")
    return obj


def display_name(law: type[ControlLaw]) -> str:
    """What tables call a plugin loaded by module or file: its own ``name``, else its class name."""
    return str(vars(law).get("name") or law.__name__)


def _import_error(kind: str, err: BaseException) -> DarcError:
    return PluginError(f"controller '{kind}' cannot be imported: {type(err).__name__}: {err}",
                     "check that its package is installed in this environment (pip install -e PATH) or the "
                     "path and class name are right")


def _from_file(kind: str, path_text: str, attr: str) -> LawInfo:
    path = Path(path_text).expanduser()
    if not path.is_file():
        raise PluginError(f"controller '{kind}': no file {path}",
                        "give the path of a .py file and a class: path/law.py:Class")
    path = path.resolve()
    module_name = "darc_plugin_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
    try:
        spec = importlib.util.spec_from_file_location(module_name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    except Exception as err:  # a plugin file can raise anything while it loads
        sys.modules.pop(module_name, None)
        raise _import_error(kind, err) from None
    if not hasattr(module, attr):
        raise PluginError(f"controller '{kind}': {path.name} defines no '{attr}'",
                        f"name one of its classes: {', '.join(_law_names(module)) or '(it has no ControlLaw class)'}")
    law = _check_law(getattr(module, attr), kind)
    return LawInfo(display_name(law), law, "file", str(getattr(module, "__version__", "")) or "unversioned",
                   _source_hash(law))


def _law_names(module: Any) -> list[str]:
    return [n for n, v in vars(module).items()
            if inspect.isclass(v) and issubclass(v, ControlLaw) and v is not ControlLaw]


def _from_module(kind: str, module_name: str, attr: str) -> LawInfo:
    try:
        module = importlib.import_module(module_name)
        obj = getattr(module, attr)
    except Exception as err:  # ImportError, AttributeError, or the plugin's own error at import
        raise _import_error(kind, err) from None
    law = _check_law(obj, kind)
    return LawInfo(display_name(law), law, "module", _distribution_version(module_name), _source_hash(law))


def _distribution_version(module_name: str) -> str:
    top = module_name.partition(".")[0]
    for dist in importlib.metadata.packages_distributions().get(top, []):
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return "unknown"


def _file_part(kind: str) -> str | None:
    """The file of a ``path/law.py:Class`` kind (None for any other kind)."""
    where, colon, _ = kind.rpartition(":")
    return where if colon and where and (where.endswith(".py") or "/" in where or "\\" in where) else None


def _stamp(kind: str) -> tuple[int, int] | None:
    """A file plugin's modification time and size: an edited file is loaded again, not served from the cache."""
    path = _file_part(kind)
    try:
        st = Path(path).expanduser().stat() if path else None
    except OSError:
        return None
    return (st.st_mtime_ns, st.st_size) if st else None


@cache
def _lookup(kind: str, stamp: tuple[int, int] | None = None) -> LawInfo:
    if kind in BUILTINS:
        law = BUILTINS[kind]
        return LawInfo(kind, law, "built-in", __version__, _source_hash(law))
    if ":" in kind:
        where, _, attr = kind.rpartition(":")
        if not where or not attr.isidentifier():
            raise DarcError(f"controller '{kind}' is not 'module:Class' or 'path/law.py:Class'", _plugin_fix())
        if _file_part(kind):
            return _from_file(kind, where, attr)
        return _from_module(kind, where, attr)
    for ep in _entry_points():
        if ep.name == kind:
            try:
                obj = ep.load()
            except Exception as err:  # the plugin's own import error
                raise _import_error(kind, err) from None
            law = _check_law(obj, kind)
            dist = ep.dist.name if ep.dist is not None else "unknown"
            version = ep.dist.version if ep.dist is not None else "unknown"
            return LawInfo(kind, law, f"entry point ({dist})", version, _source_hash(law))
    close = difflib.get_close_matches(kind, [*BUILTINS, *(ep.name for ep in _entry_points())], n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    raise DarcError(f"unknown controller '{kind}'", hint + _plugin_fix())


def lookup(kind: str) -> LawInfo:
    """The law ``kind`` names (cached per process, a file per version of it); a :class:`DarcError` says why
    it cannot be had."""
    return _lookup(kind, _stamp(kind))


def available() -> list[LawInfo]:
    """Every controller this environment has: the built-ins, then the installed plugins (entry points).

    A plugin whose name is a built-in's is refused (:class:`DarcError`), as is one that cannot be imported.
    """
    check_plugin_names()
    plugins = sorted(_entry_points(), key=lambda e: e.name)
    return [lookup(name) for name in BUILTINS] + [lookup(ep.name) for ep in plugins]


def check_plugin_names() -> None:
    """Refuse installed plugins that shadow a built-in (called before a plugin runs)."""
    for ep in _entry_points():
        if ep.name in BUILTINS:
            dist = ep.dist.name if ep.dist is not None else "a plugin"
            raise PluginError(f"the installed plugin {dist} names a controller '{ep.name}', which is a built-in",
                            f"rename its entry point in the '{ENTRY_POINT_GROUP}' group")


def resolve_params(info: LawInfo, robot: Any, given: dict[str, Any], source: str = "config") -> BaseModel:
    """The law's :attr:`~ControlLaw.Params` from its per-robot defaults under ``[controller.params]``."""
    law = info.law
    fields = law.Params.model_fields
    for key in given:
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            known = ", ".join(fields) or "none"
            raise DarcError(f"{source}: key 'controller.params.{key}' is not a parameter of controller "
                            f"'{info.name}'{hint}", f"its parameters: {known} (`darc controllers show {info.name}`)")
    robot_name = getattr(robot, "name", "this robot")
    try:
        defaults = law.defaults(robot)
    except Exception as err:  # the plugin's own code
        raise PluginError(f"controller '{info.name}': defaults() raised {type(err).__name__}: {err}",
                          "fix the plugin's defaults(robot)") from None
    if not isinstance(defaults, Mapping):
        raise PluginError(f"controller '{info.name}': defaults() returned {type(defaults).__name__} for "
                          f"{robot_name}, not a dict of its parameters", "return a dict from defaults(robot)")
    try:
        return law.Params.model_validate({**defaults, **given})
    except ValidationError as err:
        line = pydantic_error_line(source, err).replace("key '", "key 'controller.params.", 1)
        if set(given) & {str(e["loc"][0]) for e in err.errors() if e["loc"]}:  # what the user gave
            raise DarcError(f"{line} (controller '{info.name}')",
                            f"see `darc controllers show {info.name}` for its parameters") from None
        what = line.removeprefix(f"{source}: ")
        raise PluginError(f"controller '{info.name}': its defaults() for {robot_name} are refused by its Params: "
                          f"{what}", "fix the plugin's defaults(robot) or its Params") from None


def plain_params(params: BaseModel) -> dict[str, Any]:
    """The parameters as plain data for config.toml (numbers, strings, lists)."""
    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        return v
    return {k: plain(v) for k, v in params.model_dump().items()}
