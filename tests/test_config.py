"""Config resolution (docs/design.md §5): defaults ← robot ← scenario ← --config ← flags; rebasing a saved config."""

from __future__ import annotations

from pathlib import Path

import pytest

from darc_cli.config import dump_toml, resolve_config


def _saved(tmp_path: Path, **overrides) -> Path:  # type: ignore[no-untyped-def]
    """A fully resolved config written as a run folder's config.toml."""
    cfg, _ = resolve_config(None, overrides)
    path = tmp_path / "config.toml"
    path.write_text(dump_toml(cfg.model_dump(mode="json", exclude_none=True)))
    return path


CUSTOM = {"scenario": "payload", "seed": 7, "controller": {"kind": "darc", "K": [900.0] * 6}}


def test_a_saved_config_resolves_to_itself(tmp_path: Path) -> None:
    """Re-resolving a resolved config changes nothing."""
    saved = _saved(tmp_path, **CUSTOM)
    assert resolve_config(saved)[0] == resolve_config(None, CUSTOM)[0]


@pytest.mark.parametrize(
    "change",
    [{"scenario": "nominal"}, {"robot": "ur10"}, {"controller": {"parameters": "payload"}},
     {"robot": "ur10", "scenario": "disturbance"}],
)
def test_a_flag_that_changes_scenario_robot_or_set_rebases_the_file(tmp_path: Path, change: dict) -> None:
    """`--config run/config.toml -s nominal` is the nominal scenario (not the file's payload under a new name),
    `-r ur10` gets ur10's gains, bounds and friction, `-p payload` its 10 bounds; the file's own settings stay."""
    saved = _saved(tmp_path, **CUSTOM)
    rebased, _ = resolve_config(saved, change)
    direct = {**CUSTOM, **change, "controller": {**CUSTOM["controller"], **change.get("controller", {})}}
    assert rebased == resolve_config(None, direct)[0]
    assert rebased.seed == 7 and rebased.controller.K == (900.0,) * 6


def test_nominal_rebase_has_no_payload_and_no_friction(tmp_path: Path) -> None:
    cfg, _ = resolve_config(_saved(tmp_path, **CUSTOM), {"scenario": "nominal"})
    assert cfg.scenario == "nominal" and cfg.plant.payload.mass == 0.0
    assert set(cfg.plant.viscous) == {0.0} and set(cfg.plant.coulomb) == {0.0}


def test_a_relative_urdf_path_is_stored_absolute(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run with --urdf can be reproduced and replayed from any folder."""
    from darc_cli.robot import load_robot

    urdf = tmp_path / "arm.urdf"
    urdf.write_text(load_robot("puma560").urdf_path.read_text())
    monkeypatch.chdir(tmp_path)
    cfg, _ = resolve_config(None, {"urdf": "arm.urdf", "ee_frame": "tool0", "robot": "arm"})
    assert Path(cfg.urdf).is_absolute() and Path(cfg.urdf) == urdf.resolve()


def test_rebase_follows_the_scenarios_own_trajectory(tmp_path: Path) -> None:
    """A convergence run (lissajous, its scenario's path) rebased to nominal runs nominal's default path;
    a path the file chose itself stays."""
    saved = _saved(tmp_path, scenario="convergence")
    assert resolve_config(saved)[0].trajectory == "lissajous"
    moved, _ = resolve_config(saved, {"scenario": "nominal"})
    assert moved == resolve_config(None, {"scenario": "nominal"})[0]
    own = _saved(tmp_path, scenario="payload", trajectory="helix")
    kept, _ = resolve_config(own, {"scenario": "nominal"})
    assert kept == resolve_config(None, {"scenario": "nominal", "trajectory": "helix"})[0]


def test_a_new_robot_drops_the_files_own_urdf(tmp_path: Path) -> None:
    """`--config <user-URDF run> -r ur10` is ur10, not the file's URDF under another name."""
    urdf = str(Path("robots/puma560.urdf").resolve())
    saved = _saved(tmp_path, urdf=urdf, ee_frame="tool0", scenario="payload")
    cfg, robot = resolve_config(saved, {"robot": "ur10"})
    assert cfg.urdf is None and robot.name == "ur10"
    assert cfg == resolve_config(None, {"robot": "ur10", "scenario": "payload"})[0]
