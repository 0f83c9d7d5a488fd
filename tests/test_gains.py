"""Controller gains (darc_cli/gains.py): a robot TOML's defaults and a run config's gains obey one rule set.

Every gain, given wrong in either file, is refused in one line naming the file and the key, with the
same words in both (the two schemas are one).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.config import ControllerConfig
from darc_cli.gains import GAIN_NAMES, Gains, RobotGains
from darc_cli.robot import RobotSpec, robots_dir

runner = CliRunner()
POSITIVE = ("K", "Lambda", "epsilon", "ct_Kp", "ct_Kd")
PD = "must be positive definite: every diagonal entry > 0"
#: (gain, bad value, what the error line says about it)
BAD_GAINS = [
    *((name, "[1.0, 1.0, 0.0, 1.0, 1.0, 1.0]", PD) for name in POSITIVE),
    *((name, "[1.0, 1.0, -2.0, 1.0, 1.0, 1.0]", PD) for name in ("Lambda", "ct_Kd")),
    ("delta_d", "[1.0, 1.0, -0.5, 1.0, 1.0, 1.0]", "must be ≥ 0 (got [1.0, 1.0, -0.5, 1.0, 1.0, 1.0])"),
    ("k_e", "-1.0", "must be ≥ 0"),
    ("epsilon", "[1.0, 1.0]", "needs 6 values (got 2)"),
    ("ct_Kp", "[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]", "needs 6 values (got 7)"),
    ("K", "[1.0, 1.0, 1.0, 1.0, 1.0, inf]", "must be a finite number"),
    ("Lambda", '[1.0, 1.0, 1.0, 1.0, 1.0, "1"]', "must be a number (got '1')"),
]


def _robot_with(tmp_path: Path, gain: str, value: str) -> Path:
    """ur5's TOML with one ``[controller]`` gain replaced (its URDF found as the shipped file finds it)."""
    text = (robots_dir() / "ur5.toml").read_text()
    text, n = re.subn(rf"(?m)^{gain} = .*$", f"{gain} = {value}", text, count=1)
    assert n == 1
    path = tmp_path / "ur5.toml"
    path.write_text(text)
    return path


def test_both_files_share_one_gains_schema() -> None:
    """The robot's defaults and the run config's gains are the same model: same fields, same validators."""
    assert issubclass(RobotGains, Gains) and issubclass(ControllerConfig, Gains)
    assert RobotSpec.model_fields["controller"].annotation is RobotGains
    assert set(GAIN_NAMES) | {"k_e"} == set(Gains.model_fields) == set(RobotGains.model_fields)
    assert list(ControllerConfig.model_fields)[:2] == ["kind", "parameters"]  # a config.toml lists them first


@pytest.mark.parametrize(("gain", "value", "said"), BAD_GAINS)
def test_a_bad_gain_in_a_robot_toml_is_one_line_naming_its_key(tmp_path: Path, gain: str, value: str,
                                                               said: str) -> None:
    """`darc robots show FILE` with a bad gain: exit 2, one line `FILE: key 'controller.<gain>…' <rule>`."""
    path = _robot_with(tmp_path, gain, value)
    result = runner.invoke(app, ["robots", "show", str(path)], terminal_width=200)
    one_line_error(result, f"{path}: key 'controller.{gain}", said)


@pytest.mark.parametrize(("gain", "value", "said"), BAD_GAINS)
def test_a_bad_gain_in_a_config_is_the_same_line(tmp_path: Path, gain: str, value: str, said: str) -> None:
    """`darc simulate --config FILE` with the same bad gain: the same words, naming the config, no run folder."""
    path = tmp_path / "C.toml"
    path.write_text(f"[controller]\n{gain} = {value}\n")
    out = tmp_path / "runs"
    result = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(out), "--config", str(path)],
                           terminal_width=200)
    one_line_error(result, f"{path}: key 'controller.{gain}", said)
    assert not out.exists() or not any(out.iterdir())


def test_a_misspelt_robot_gain_names_the_gain_it_meant(tmp_path: Path) -> None:
    """A robot TOML's `Lambdaa = …` (so Lambda is missing) is named with its probable spelling."""
    text = (robots_dir() / "ur5.toml").read_text().replace("\nLambda = ", "\nLambdaa = ", 1)
    path = tmp_path / "ur5.toml"
    path.write_text(text)
    result = runner.invoke(app, ["robots", "show", str(path)], terminal_width=200)
    one_line_error(result, "key 'controller.Lambdaa' is not a known field (did you mean 'Lambda'?)")
