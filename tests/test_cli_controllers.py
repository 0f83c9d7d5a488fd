"""`darc controllers` and `darc controllers show`: what laws there are and what each one's parameters are."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.control.registry import BUILTINS

runner = CliRunner()

PLUGIN = '''
"""Joint damping, for trying plugins.

A second paragraph that `show` leaves out."""
from pydantic import BaseModel, Field
from darc_cli.control import ControlLaw

class Damp(ControlLaw):
    """Joint damping τ = -k_d q̇.

    More text."""
    name = "damp"
    summary = "joint damping"

    class Params(BaseModel):
        kd: float = Field(2.0, gt=0, description="damping, N·m·s/rad")
        limit: float = Field(50.0, le=500, description="torque clip, N·m")

    @classmethod
    def defaults(cls, robot):
        return {"kd": 3.0 if robot.name == "ur5" else 7.0}

    def compute(self, step, out):
        return -self.params.kd * step.v
'''


def _plugin(tmp_path: Path) -> str:
    (tmp_path / "law.py").write_text(PLUGIN)
    return f"{tmp_path / 'law.py'}:Damp"


def test_controllers_lists_every_builtin_with_origin_version_and_summary() -> None:
    """`darc controllers` is a table of every built-in: name, origin built-in, darc's version, its summary."""
    from darc_cli.version import __version__

    result = runner.invoke(app, ["controllers"], terminal_width=250)
    assert result.exit_code == 0, result.output
    for name, law in BUILTINS.items():
        line = next(row for row in result.output.splitlines() if row.startswith(f"│ {name} "))
        assert "built-in" in line and __version__ in line and law.summary[:40] in line, line


def test_controllers_json_is_one_object_per_law() -> None:
    """`darc controllers --json` gives name, origin, version and summary of each law, built-ins first."""
    result = runner.invoke(app, ["controllers", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)
    assert [r["name"] for r in rows[: len(BUILTINS)]] == list(BUILTINS)
    assert all({"name", "origin", "version", "summary"} <= set(r) for r in rows)


def test_show_builtin_gives_its_gains_with_the_robots_defaults() -> None:
    """`show pd --robot puma560` names pd's gains with their descriptions and the Puma's default values."""
    from darc_cli.config import resolve_config

    result = runner.invoke(app, ["controllers", "show", "pd", "--robot", "puma560"], terminal_width=250)
    assert result.exit_code == 0, result.output
    K = resolve_config(None, {"robot": "puma560", "controller": {"kind": "pd"}})[0].controller.K
    assert "K_p = KΛ" in result.output  # the docstring's first paragraph
    for gain in BUILTINS["pd"].gains:
        assert f" {gain} " in result.output
    assert "(" + ", ".join(f"{k:g}" for k in K) + ")" in result.output
    assert "PD adds nominal G_x" in result.output  # a description from the [controller] schema


def test_show_builtin_gives_bounds_from_the_schema() -> None:
    """`show darc` lists k_e with its bound ≥ 0 and θ's bounds among DARC's gains."""
    result = runner.invoke(app, ["controllers", "show", "darc"], terminal_width=250)
    assert result.exit_code == 0, result.output
    line = next(row for row in result.output.splitlines() if " k_e " in row)
    assert "≥ 0" in line
    assert "theta_min" in result.output and "θ lower bounds" in result.output


def test_show_plugin_gives_its_params_with_units_bounds_and_per_robot_defaults(tmp_path: Path) -> None:
    """A file plugin's Params: descriptions with units, bounds gt/le, defaults from defaults(robot) or the field."""
    kind = _plugin(tmp_path)
    for robot, kd in (("ur5", "3"), ("ur10", "7")):
        result = runner.invoke(app, ["controllers", "show", kind, "--robot", robot], terminal_width=250)
        assert result.exit_code == 0, result.output
        lines = result.output.splitlines()
        assert lines[0].startswith("damp") and "file" in lines[0]
        assert "Joint damping τ = -k_d q̇." in result.output and "More text" not in result.output
        kd_line = next(row for row in lines if " kd " in row)
        assert f" {kd} " in kd_line and "> 0" in kd_line and "N·m·s/rad" in kd_line
        limit_line = next(row for row in lines if " limit " in row)
        assert " 50 " in limit_line and "≤ 500" in limit_line and "N·m" in limit_line


def test_show_unknown_name_is_one_line_with_did_you_mean() -> None:
    """`show dracc`: one line 'unknown controller' suggesting darc, exit 2."""
    one_line_error(runner.invoke(app, ["controllers", "show", "dracc"]), "unknown controller 'dracc'",
                   "did you mean 'darc'")


def test_show_plugin_whose_defaults_are_refused_is_one_line(tmp_path: Path) -> None:
    """`show` of a plugin whose defaults() breaks its own Params: one line naming it, nothing else printed."""
    (tmp_path / "law.py").write_text(PLUGIN.replace('3.0 if', '-3.0 if'))
    one_line_error(runner.invoke(app, ["controllers", "show", f"{tmp_path / 'law.py'}:Damp"]),
                   "controller 'damp'", "defaults()", "kd", "must be > 0")


@pytest.mark.process
def test_help_lists_controllers_without_importing_the_registry() -> None:
    """`darc --help` lists the group; importing the CLI does not import the laws (it stays fast)."""
    import subprocess
    import sys

    result = runner.invoke(app, ["--help"], terminal_width=200)
    assert result.exit_code == 0 and "controllers" in result.output
    code = "import sys, darc_cli.cli; print('darc_cli.control.registry' in sys.modules, 'pinocchio' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.process
def test_an_installed_plugin_named_like_a_builtin_is_refused(tmp_path: Path) -> None:
    """A distribution on the path whose `darc.controllers` entry point is named `pd`: `darc controllers` refuses it
    in one line naming the distribution, and `--controller pd` still runs darc's own PD."""
    site = tmp_path / "site"
    info = site / "shadow_pd-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: shadow-pd\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[darc.controllers]\npd = shadow_law:Law\n")
    (site / "shadow_law.py").write_text("from darc_cli.control import ControlLaw\n\nclass Law(ControlLaw):\n"
                                        "    def compute(self, step, out):\n        return None\n")
    env = {**os.environ, "PYTHONPATH": f"{site}:{os.environ.get('PYTHONPATH', '')}"}
    listed = subprocess.run([sys.executable, "-m", "darc_cli", "controllers"], capture_output=True, text=True, env=env)
    assert listed.returncode == 2 and "Traceback" not in listed.stderr
    lines = [line for line in (listed.stdout + listed.stderr).splitlines() if line.strip()]
    assert len(lines) == 1 and "shadow-pd" in lines[0] and "'pd', which is a built-in" in lines[0], lines
    run = subprocess.run([sys.executable, "-m", "darc_cli", "simulate", "-c", "pd", "--duration", "0.05", "--quiet",
                          "--no-mcap", "--no-rrd", "--out", str(tmp_path / "logs")], capture_output=True, text=True,
                         env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = next((tmp_path / "logs").glob("*/summary.json")).read_text()
    assert '"controller": "pd"' in summary and "controller_plugin" not in summary
