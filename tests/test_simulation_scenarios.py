"""A scenario's path follows the robot: every shipped scenario on every shipped robot runs, or is
refused in one line that names the fix."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from darc_cli.config import resolve_config, shipped_scenarios
from darc_cli.errors import DarcError
from darc_cli.robot import shipped_robot_names
from darc_cli.simulation import prepare
from darc_cli.trajectories import trajectories_dir

IDENTIFICATION = ("identification", "identification-noisy", "identification-not-in-span")


@pytest.mark.parametrize("scenario", shipped_scenarios())
def test_every_shipped_scenario_runs_on_every_shipped_robot_or_says_why_in_one_line(scenario: str) -> None:
    """Each (scenario, robot) prepares, or raises one DarcError line: a missing designed path names
    `darc trajectories design -r ROBOT`."""
    for robot in shipped_robot_names():
        try:
            prep = prepare({"robot": robot, "scenario": scenario, "duration": 0.2})
        except DarcError as err:
            text = str(err)
            assert "\n" not in text
            if scenario in IDENTIFICATION:
                assert f"darc trajectories design -r {robot}" in text and f"excite-{robot}" in text, text
            continue
        assert prep.config.robot == robot


@pytest.mark.parametrize("scenario", IDENTIFICATION)
@pytest.mark.parametrize("robot", ["ur5", "ur10"])
def test_a_scenarios_designed_path_is_the_robots_own(scenario: str, robot: str) -> None:
    """The identification scenarios name excite-ur5; on ur10 they run excite-ur10, not given by the user."""
    cfg, _ = resolve_config(None, {"robot": robot, "scenario": scenario, "duration": 0.2})
    assert cfg.trajectory == f"excite-{robot}"
    assert cfg.darc is not None and "trajectory" not in cfg.darc.given


def test_a_path_the_user_names_is_theirs_and_the_refusal_names_the_robots_variant() -> None:
    """-t excite-ur5 on ur10 is not replaced; it is refused with the fix `-t excite-ur10`."""
    with pytest.raises(DarcError, match=r"not meant for ur10.*-t excite-ur10") as err:
        prepare({"robot": "ur10", "scenario": "identification", "trajectory": "excite-ur5", "duration": 0.2})
    assert "\n" not in str(err.value)


def test_a_run_config_rebased_on_another_robot_follows_back(tmp_path: Path) -> None:
    """A ur10 identification config (excite-ur10 resolved) rerun with -r ur5 runs excite-ur5."""
    from darc_cli.config import dump_toml

    cfg, _ = resolve_config(None, {"robot": "ur10", "scenario": "identification", "duration": 0.2})
    path = tmp_path / "config.toml"
    path.write_text(dump_toml(cfg.model_dump(mode="json", exclude_none=True)))
    again, _ = resolve_config(path, {"robot": "ur5"})
    assert again.trajectory == "excite-ur5"
    same, _ = resolve_config(path)
    assert same.trajectory == "excite-ur10"


def _circle_spec(path: Path, name: str, skip_for: str | None = None) -> None:
    skip = f'\n[robots.{skip_for}]\nskip = "too wide for {skip_for}"\n' if skip_for else ""
    path.write_text(f'kind = "circle"\nname = "{name}"\nradius = 0.05\nperiod = 2.0\nturns = 1\nramp = 0.5\n{skip}')


def test_a_user_scenario_path_skipped_for_a_robot_takes_its_variant_file_beside_it(tmp_path: Path) -> None:
    """A scenario file naming reach.toml (skipped for ur10) runs reach-ur10.toml, from the same folder, on ur10."""
    _circle_spec(tmp_path / "reach.toml", "reach", skip_for="ur10")
    _circle_spec(tmp_path / "reach-ur10.toml", "reach-ur10")
    scenario = tmp_path / "mine.toml"
    scenario.write_text(f'trajectory = "{tmp_path / "reach.toml"}"\n')
    cfg, _ = resolve_config(None, {"robot": "ur10", "scenario": str(scenario), "duration": 0.2})
    assert cfg.trajectory == str(tmp_path / "reach-ur10.toml")
    ur5, _ = resolve_config(None, {"robot": "ur5", "scenario": str(scenario), "duration": 0.2})
    assert ur5.trajectory == str(tmp_path / "reach.toml")
    (tmp_path / "reach-ur10.toml").unlink()
    with pytest.raises(DarcError, match=r"not meant for it, and ur10 has no variant 'reach-ur10'.*"
                                        r"darc trajectories design -r ur10"):
        resolve_config(None, {"robot": "ur10", "scenario": str(scenario), "duration": 0.2})


def _darc(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "darc_cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.process
def test_cli_identification_runs_on_ur10_and_is_refused_in_one_line_on_puma560(tmp_path: Path) -> None:
    """`darc simulate -r ur10 -s identification` runs excite-ur10; on puma560 exit 2, one line, no folder."""
    assert (trajectories_dir() / "excite-ur10.toml").is_file()
    ok = _darc("simulate", "-r", "ur10", "-s", "identification", "--duration", "0.2", "--out", str(tmp_path / "a"),
               cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert next(p.name for p in (tmp_path / "a").iterdir()).endswith("-ur10-darc-excite-ur10-identification")
    bad = _darc("simulate", "-r", "puma560", "-s", "identification", "--duration", "0.2", "--out",
                str(tmp_path / "b"), cwd=tmp_path)
    assert bad.returncode == 2
    lines = bad.stderr.strip().splitlines()
    assert len(lines) == 1 and "darc trajectories design -r puma560" in lines[0], bad.stderr
    assert "Traceback" not in bad.stderr and not (tmp_path / "b").exists()
