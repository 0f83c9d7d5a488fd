"""Plugin controllers given as real files: bad ones are refused before a run, failing ones stop it cleanly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app

runner = CliRunner()
ROOT = Path(__file__).parents[1]

HEADER = """
import numpy as np
from pydantic import BaseModel, Field
from darc_cli.control import ControlLaw

class P(BaseModel):
    kd: float = Field(1.0, gt=0, description="damping, N·m·s/rad")
"""


def _write(tmp_path: Path, body: str, name: str = "law.py") -> Path:
    path = tmp_path / name
    path.write_text(HEADER + textwrap.dedent(body))
    return path


def _simulate(tmp_path: Path, kind: str, *extra: str) -> tuple[object, Path]:
    logs = tmp_path / "logs"
    result = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--duration", "0.2", "--out", str(logs),
                                 "--controller", kind, *extra])
    return result, logs


# ------------------------------------------------------------------ refused before the run

REFUSED = {
    "syntax error": ("def f(:\n", "X", ["cannot be imported", "SyntaxError"]),
    "import error inside": ("import nosuchmodule_for_darc\n", "X", ["cannot be imported", "nosuchmodule_for_darc"]),
    "missing class": ("class Law(ControlLaw):\n    def compute(self, step, out): return np.zeros(6)\n", "Lwa",
                      ["defines no 'Lwa'", "Law"]),
    "not a ControlLaw": ("class Law:\n    def compute(self, step, out): return np.zeros(6)\n", "Law",
                         ["is the class Law, not a darc_cli.control.ControlLaw subclass"]),
    "not a class": ("Law = 3\n", "Law", ["is a int, not a darc_cli.control.ControlLaw subclass"]),
    "no compute": ("class Law(ControlLaw):\n    pass\n", "Law", ["does not define compute(step, out)"]),
    "Params not pydantic": ("class Law(ControlLaw):\n    Params = dict\n"
                            "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                            ["Params = <class 'dict'>, not a pydantic model"]),
    "defaults refused by Params": ("class Law(ControlLaw):\n    Params = P\n    @classmethod\n"
                                   "    def defaults(cls, robot): return {'kd': -1.0}\n"
                                   "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                                   ["controller 'Law'", "defaults() for ur5", "controller.params.kd", "must be > 0"]),
    "defaults raise": ("class Law(ControlLaw):\n    Params = P\n    @classmethod\n"
                       "    def defaults(cls, robot): raise KeyError('no table')\n"
                       "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                       ["controller 'Law'", "defaults() raised KeyError", "no table"]),
    "defaults not a dict": ("class Law(ControlLaw):\n    @classmethod\n    def defaults(cls, robot): return None\n"
                            "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                            ["controller 'Law'", "defaults() returned NoneType", "not a dict"]),
    "named like a built-in": ("class Law(ControlLaw):\n    name = 'pd'\n"
                              "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                              ["(Law) is named 'pd', a built-in's name"]),
    "__init__ raises": ("class Law(ControlLaw):\n    name = 'initr'\n    def __init__(self, ctx, params):\n"
                        "        raise ValueError('needs a 7-DOF robot')\n"
                        "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                        ["controller 'initr' failed to start", "ValueError: needs a 7-DOF robot"]),
    "reset raises": ("class Law(ControlLaw):\n    name = 'resetr'\n    def reset(self):\n"
                     "        raise RuntimeError('no state')\n"
                     "    def compute(self, step, out): return np.zeros(6)\n", "Law",
                     ["controller 'resetr' failed to start", "RuntimeError: no state"]),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_a_bad_plugin_is_one_line_naming_it_and_no_run_folder(tmp_path: Path, case: str) -> None:
    """Each bad plugin file: one line on stderr naming the plugin and its problem, exit 2, no run folder."""
    body, attr, needles = REFUSED[case]
    path = _write(tmp_path, body)
    result, logs = _simulate(tmp_path, f"{path}:{attr}")
    one_line_error(result, *needles)
    if "controller 'Law'" not in needles and "failed to start" not in " ".join(needles):
        assert str(path) in result.output  # named as the user typed it
    assert not logs.exists() or not any(logs.iterdir())


def test_a_missing_plugin_file_or_module_is_one_line(tmp_path: Path) -> None:
    """A path that is no file, and a module that is not installed: one line each naming it, exit 2."""
    result, logs = _simulate(tmp_path, f"{tmp_path / 'nope.py'}:Law")
    one_line_error(result, "no file", "nope.py")
    result, logs = _simulate(tmp_path, "nosuchpkg_for_darc.mod:Law")
    one_line_error(result, "controller 'nosuchpkg_for_darc.mod:Law' cannot be imported", "nosuchpkg_for_darc")
    assert not logs.exists() or not any(logs.iterdir())


def _params_config(tmp_path: Path, path: Path, table: str) -> Path:
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[controller]\nkind = "{path}:Law"\n[controller.params]\n{table}\n')
    return cfg


def test_an_unknown_or_bad_controller_params_key_is_one_line_naming_the_key(tmp_path: Path) -> None:
    """[controller.params] kdd: 'did you mean kd'; kd = -2: must be > 0; both name the file and key, exit 2."""
    path = _write(tmp_path, "class Law(ControlLaw):\n    Params = P\n"
                            "    def compute(self, step, out): return np.zeros(6)\n")
    logs = tmp_path / "logs"
    for table, needles in (("kdd = 2.0", ["controller.params.kdd", "did you mean 'kd'"]),
                           ("kd = -2.0", ["controller.params.kd", "must be > 0", "controller 'Law'"])):
        cfg = _params_config(tmp_path, path, table)
        result = runner.invoke(app, ["simulate", "--quiet", "--config", str(cfg), "--duration", "0.2",
                                     "--out", str(logs)])
        one_line_error(result, str(cfg), *needles)
    assert not logs.exists() or not any(logs.iterdir())


# ------------------------------------------------------------------ failing during the run

FAILING = {
    "wrong shape": ("return np.zeros(5) if step.t > 0.1 else np.zeros(6)", "returned τ of shape (5,)"),
    "NaN": ("return np.full(6, np.nan) if step.t > 0.1 else np.zeros(6)", "returned a non-finite τ"),
    "inf into out.tau": ("out.tau[:] = np.inf if step.t > 0.1 else 0.0", "returned a non-finite τ"),
    "not numbers": ("return np.array(['a'] * 6) if step.t > 0.1 else np.zeros(6)", "returned a τ that is not numbers"),
    "raises": ("if step.t > 0.1:\n            raise RuntimeError('gain table exhausted')\n        return np.zeros(6)",
               "raised RuntimeError at t = 0.101 s: gain table exhausted"),
}


@pytest.mark.parametrize("case", list(FAILING))
def test_a_plugin_failing_mid_run_leaves_an_incomplete_readable_run(tmp_path: Path, case: str) -> None:
    """τ of the wrong shape, NaN/inf or not numbers, or an exception at t > 0.1 s: exit 1 (as a diverged run),
    the folder incomplete with 'controller failed: …' naming the plugin, ≈ 100 steps kept, its MCAP readable."""
    from darc_cli.compare import load_run

    code, needle = FAILING[case]
    path = _write(tmp_path, f"class Law(ControlLaw):\n    name = 'flaky'\n    def compute(self, step, out):\n"
                            f"        {code}\n")
    result, logs = _simulate(tmp_path, f"{path}:Law")
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    assert "stopped early: the controller failed: controller 'flaky'" in result.output
    (folder,) = logs.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete"
    assert summary["stop_reason"].startswith("controller failed: controller 'flaky'")
    assert needle in summary["stop_reason"]
    assert summary["steps"] == 101
    assert summary["controller"] == "flaky" and summary["controller_plugin"]["origin"] == "file"
    run = load_run(str(folder))
    assert len(run.data.t) == 101
    listed = runner.invoke(app, ["runs", "--root", str(logs)], terminal_width=300)
    assert listed.exit_code == 0 and folder.name[:20] in listed.output


# ------------------------------------------------------------------ campaigns


def test_run_task_of_a_missing_plugin_module_returns_an_error_row() -> None:
    """A worker given a config whose controller module is not installed returns an `error` row naming it."""
    from darc_cli.campaigns.worker import Task, run_task

    row = run_task(Task(0, "k0", 'robot = "ur5"\nduration = 0.2\n[controller]\nkind = "nosuchpkg.mod:Law"\n'))
    assert row["status"] == "error" and row["steps"] == 0
    assert "controller 'nosuchpkg.mod:Law' cannot be imported" in row["stop_reason"]
    assert "\n" not in row["stop_reason"]


@pytest.mark.process
def test_a_campaign_whose_workers_cannot_import_a_plugin_fails_only_those_rows(tmp_path: Path) -> None:
    """A plugin importable in the parent but not in a worker process: its rows `error` naming it, pd's complete."""
    path = _write(tmp_path, """
        import multiprocessing
        if multiprocessing.parent_process() is not None:
            raise ImportError("this plugin needs the lab's driver, absent in worker processes")

        class Law(ControlLaw):
            name = "parentonly"
            def compute(self, step, out): return -step.v
        """)
    spec = tmp_path / "c.toml"
    spec.write_text(f'name = "plug"\nduration = 0.2\nrobot = "ur5"\n[grid]\n"controller.kind" = ["pd", "{path}:Law"]\n')
    out = tmp_path / "campaign"
    env = os.environ | {"PYTHONPATH": os.pathsep.join([*os.environ.get("PYTHONPATH", "").split(os.pathsep),
                                                       str(ROOT)]).strip(os.pathsep)}
    done = subprocess.run([sys.executable, "-m", "darc_cli", "campaign", "run", str(spec), "--workers", "2",
                           "--record", "none", "--out", str(out), "--quiet"], capture_output=True, text=True,
                          env=env, timeout=240)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr

    rows = pq.read_table(out / "runs.parquet").to_pylist()
    assert sorted(r["status"] for r in rows) == ["complete", "error"], rows
    (bad,) = [r for r in rows if r["status"] == "error"]
    assert f"controller '{path}:Law' cannot be imported" in bad["stop_reason"]
    assert "absent in worker processes" in bad["stop_reason"] and "\n" not in bad["stop_reason"]


# ------------------------------------------------------------------ compare


DAMP = "class Law(ControlLaw):\n    name = 'damp'\n    def compute(self, step, out):\n        return -{kd} * step.v\n"


def _compare(logs: Path, *extra: str) -> object:
    return runner.invoke(app, ["compare", *sorted(p.name for p in logs.iterdir()), "--root", str(logs), *extra],
                         terminal_width=250)


def test_compare_says_when_two_runs_used_different_code_of_a_plugin(tmp_path: Path) -> None:
    """A file plugin edited between two runs: the second runs the new code, and `compare` says in one line
    (and in --json's plugin_code) that the runs used different code of 'damp', with both source hashes."""
    path = _write(tmp_path, DAMP.format(kd="2.0"))
    _, logs = _simulate(tmp_path, f"{path}:Law")
    _write(tmp_path, DAMP.format(kd="20.0"))  # edited in the same process: not the cached law
    _simulate(tmp_path, f"{path}:Law")
    first, second = (json.loads((f / "summary.json").read_text()) for f in sorted(logs.iterdir()))
    sha = [s["controller_plugin"]["source_sha256"] for s in (first, second)]
    assert sha[0] != sha[1] and first["metrics"]["torque_rms"] != second["metrics"]["torque_rms"]
    result = _compare(logs)
    assert result.exit_code == 0, result.output
    (line,) = [x for x in result.output.splitlines() if "different code" in x]
    assert f"runs used different code of controller 'damp' (source {sha[0][:8]}… vs {sha[1][:8]}…)" in line
    data = json.loads(_compare(logs, "--json").output)
    assert data["plugin_code"] == [{"controller": "damp", "source_sha256": sha, "message": line.removeprefix("note: ")}]


def test_compare_of_two_runs_of_the_same_plugin_code_says_nothing_about_code(tmp_path: Path) -> None:
    """Two runs of an unchanged plugin file: no 'different code' line, plugin_code empty."""
    path = _write(tmp_path, DAMP.format(kd="2.0"))
    _, logs = _simulate(tmp_path, f"{path}:Law")
    _simulate(tmp_path, f"{path}:Law", "--seed", "3")
    assert "different code" not in _compare(logs).output
    assert json.loads(_compare(logs, "--json").output)["plugin_code"] == []


# ------------------------------------------------------------------ everywhere a built-in runs

DAMPED = """
import pinocchio as pin

class Damped(ControlLaw):
    name = "damped"
    Params = P

    def compute(self, step, out):
        out.F_s1[:] = 2000.0 * step.e + 100.0 * self.params.kd * step.e_dot
        g = pin.computeGeneralizedGravity(self.ctx.model, self.ctx.data, step.q)
        return step.J.T @ out.F_s1 + g
"""


@pytest.mark.parametrize("engine", ["pinocchio", "mujoco"])
def test_a_file_plugin_runs_on_either_plant_engine(tmp_path: Path, engine: str) -> None:
    """A file plugin on the Pinocchio and the MuJoCo plant: completes, tracks, names itself and its source."""
    if engine == "mujoco":
        pytest.importorskip("mujoco")
    from darc_cli.simulation import simulate

    path = _write(tmp_path, DAMPED)
    result = simulate({"robot": "ur5", "scenario": "nominal", "duration": 0.3, "plant": {"engine": engine},
                       "controller": {"kind": f"{path}:Damped", "params": {"kd": 2.0}}}, keep_trace=False)
    assert result.completed and result.metrics.position_rms_mm < 5.0
    plugin = result.config.controller.plugin
    assert plugin is not None and (plugin.name, plugin.origin) == ("damped", "file")
    assert len(plugin.source_sha256) == 16
