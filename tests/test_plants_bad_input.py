"""Bad plant settings (docs/design.md §9): one line, exit 2, before a run folder is made."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app

runner = CliRunner()


def _simulate(out: Path, *args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["simulate", "--quiet", "--out", str(out), "--duration", "0.2", *args],
                         terminal_width=300)


BAD_PLANT = [
    ('[plant]\nengine = "bullet"\n', "plant.engine"),
    ('[plant.mujoco]\ncoulomb = "coulomb"\n', "plant.mujoco.coulomb"),
    ("[plant.elasticity]\nenabled = true\nstiffness = [-1.0, 1e4, 1e4, 1e4, 1e4, 1e4]\n", "must be > 0"),
    ("[plant.elasticity]\nenabled = true\nstiffness = [0.0, 1e4, 1e4, 1e4, 1e4, 1e4]\n", "must be > 0"),
    ("[plant.elasticity]\nenabled = true\ndamping = [1.0, 1.0, -1.0, 1.0, 1.0, 1.0]\n", "negative damping"),
    ('[plant.elasticity]\nenabled = true\nencoder = "both"\n', "plant.elasticity.encoder"),
    ("[plant]\nactuation_delay = 0.0015\n", "not a whole number"),
    ("[plant]\nactuation_delay = 0.0020001\n", "not a whole number"),
    ("[plant]\nactuation_delay = -0.001\n", "plant.actuation_delay"),
    ("[plant]\nactuator_lag = [0.01, 0.01, -0.01, 0.01, 0.01, 0.01]\n", "time constants must be ≥ 0"),
    ("[sensing]\nvelocity_cutoff = 500.0\n", "Nyquist"),
    ("[sensing]\nvelocity_cutoff = 2000.0\n", "Nyquist"),
    ("[sensing]\nvelocity_cutoff = -5.0\n", "sensing.velocity_cutoff"),
    ('[[disturbance.sources]]\nkind = "gust"\n', "disturbance.sources[0].kind"),
    ("[[disturbance.sources]]\nkind = 'sine'\nfrequency = 0.0\n", "disturbance.sources[0].frequency"),
    ('[plant]\nengine = "mujoco"\n[plant.elasticity]\nenabled = true\n', "pinocchio engine only"),
]


@pytest.mark.parametrize(("text", "needle"), BAD_PLANT)
def test_bad_plant_config_fails_before_anything_runs(tmp_path: Path, text: str, needle: str) -> None:
    """Unknown engine or friction law, non-physical springs, delays off the period grid, cut-off at or above
    Nyquist, malformed wrench sources: one line naming the field, exit 2, no folder."""
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "runs"
    one_line_error(_simulate(out, "--config", str(cfg)), needle)
    assert not out.exists() or not any(out.iterdir())


def test_unknown_engine_flag_is_one_line(tmp_path: Path) -> None:
    """`--plant bullet`: one line listing the engines, exit 2, no folder."""
    one_line_error(_simulate(tmp_path, "--plant", "bullet"), "'pinocchio' or 'mujoco'")
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


def test_the_nyquist_and_period_checks_follow_the_rate(tmp_path: Path) -> None:
    """At 250 Hz a 2 ms delay is half a period and a 150 Hz cut-off is above Nyquist (both fine at 1 kHz)."""
    delay, cutoff = tmp_path / "d.toml", tmp_path / "c.toml"
    delay.write_text("[plant]\nactuation_delay = 0.002\n")
    cutoff.write_text("[sensing]\nvelocity_cutoff = 150.0\n")
    one_line_error(_simulate(tmp_path / "a", "--config", str(delay), "--rate", "250"), "0.5 control periods")
    one_line_error(_simulate(tmp_path / "b", "--config", str(cutoff), "--rate", "250"), "Nyquist frequency 125 Hz")


def test_elasticity_needs_the_robots_springs(tmp_path: Path) -> None:
    """A robot TOML without [elasticity] (puma560) and no stiffness in the config: one line saying where to add it."""
    cfg = tmp_path / "e.toml"
    cfg.write_text("[plant.elasticity]\nenabled = true\n")
    one_line_error(_simulate(tmp_path / "runs", "-r", "puma560", "--config", str(cfg)), "gives no joint stiffness")


@pytest.mark.process
def test_mujoco_refuses_puma560s_massless_link_in_one_line(tmp_path: Path) -> None:
    """puma560's link 1 (mass 0, inertia diag(0, 0.35, 0): no rigid body) loads in Pinocchio, not MuJoCo."""
    out = tmp_path / "runs"
    one_line_error(_simulate(out, "-r", "puma560", "--plant", "mujoco"), "MuJoCo cannot", "link1")
    assert not out.exists() or not any(out.iterdir())


def test_a_robot_toml_with_a_negative_spring_is_one_line(tmp_path: Path) -> None:
    """A robot TOML whose [elasticity] stiffness is negative is refused when the robot loads."""
    from darc_cli.robot import robots_dir

    text = (robots_dir() / "ur5.toml").read_text().replace("stiffness = [2.5e4", "stiffness = [-2.5e4")
    path = tmp_path / "ur5_bad.toml"
    path.write_text(text)
    one_line_error(_simulate(tmp_path / "runs", "-r", str(path)), "elasticity.stiffness")
