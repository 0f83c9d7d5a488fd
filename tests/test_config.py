"""Config resolution (docs/design.md §5): defaults ← robot ← scenario ← --config ← flags; rebasing a saved config."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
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


# --------------------------------------------------------------------------
# Bad or tricky input: the rebasing rule, strict types, non-finite values, unreadable files, flags
# --------------------------------------------------------------------------


ROOT = Path(__file__).parents[1]
runner = CliRunner()
UR5_VISCOUS = [2.0, 2.0, 1.5, 0.5, 0.5, 0.5]  # robots/ur5.toml [friction]


def _simulate(out: Path, *args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(out), *args], terminal_width=200)


def _refused(out: Path, *args: str, needles: tuple[str, ...]) -> None:
    """One line, exit 2, no traceback, and no run folder."""
    one_line_error(_simulate(out, *args), *needles)
    assert not out.exists() or not any(out.iterdir())


def _run_config(out: Path) -> dict:
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    return tomllib.loads((folder / "config.toml").read_text())


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --------------------------------------------------------------------------
# Rebasing: a hand-made file's keys win; only what a darc-written config inherited follows a new context
# --------------------------------------------------------------------------

HAND_MADE = [
    # (file, flags, key, value): keys equal to the old (nominal / payload) and to the new scenario's values
    ("[plant]\ncoulomb = [0, 0, 0, 0, 0, 0]\n", {"scenario": "payload"}, ("plant", "coulomb"), (0.0,) * 6),
    ('scenario = "payload"\n[plant.payload]\nmass = 3.0\n', {"scenario": "nominal"}, ("plant", "payload", "mass"),
     3.0),
    ('scenario = "payload"\n[plant]\nfriction_scale = 1.0\n', {"scenario": "nominal"}, ("plant", "viscous"),
     tuple(UR5_VISCOUS)),
    ("[plant]\nviscous = [2.0, 2.0, 1.5, 0.5, 0.5, 0.5]\n", {"scenario": "nominal"}, ("plant", "viscous"),
     tuple(UR5_VISCOUS)),
    ('trajectory = "circle"\n', {"scenario": "convergence"}, ("trajectory",), "circle"),
    ("[controller]\nparameters = 'payload+friction'\n", {"robot": "ur10"}, ("controller", "parameters"),
     "payload+friction"),
]


@pytest.mark.parametrize(("text", "flags", "key", "value"), HAND_MADE)
def test_a_hand_made_files_keys_always_win(tmp_path: Path, text: str, flags: dict, key: tuple, value: object) -> None:
    """A key written in a hand-made file wins over a new scenario or robot, whatever value it holds."""
    cfg, _ = resolve_config(_write(tmp_path / "C.toml", text), flags)
    got: object = cfg
    for part in key:
        got = getattr(got, part)
    assert got == value


@pytest.mark.process
def test_the_issue_example_runs_with_the_users_coulomb(tmp_path: Path) -> None:
    """`simulate --scenario payload --config C.toml` with `[plant] coulomb = 0` runs (and writes) zero Coulomb."""
    c = _write(tmp_path / "C.toml", "duration = 0.05\n[plant]\ncoulomb = [0, 0, 0, 0, 0, 0]\n")
    result = _simulate(tmp_path / "runs", "--scenario", "payload", "--config", str(c))
    assert result.exit_code == 0, result.output
    written = _run_config(tmp_path / "runs")
    assert written["plant"]["coulomb"] == [0.0] * 6
    assert written["plant"]["viscous"] == UR5_VISCOUS and written["plant"]["payload"]["mass"] == 3.0
    assert written["darc"]["written_by"] == "darc"
    assert set(written["darc"]["given"]) == {"duration", "plant.coulomb", "scenario"}


def _darc_written(tmp_path: Path, overrides: dict, name: str = "config.toml") -> Path:
    cfg, _ = resolve_config(None, overrides)
    return _write(tmp_path / name, dump_toml(cfg.model_dump(mode="json", exclude_none=True)))


@pytest.mark.parametrize("change", [{"scenario": "nominal"}, {"robot": "ur10"}, {"scenario": "disturbance"},
                                    {"controller": {"parameters": "payload"}}])
def test_a_darc_written_config_keeps_what_the_user_gave_even_if_it_equals_the_old_scenario(
        tmp_path: Path, change: dict) -> None:
    """A payload run whose mass 3 kg was given by hand (= payload's 60 %) keeps 3 kg when rebased; its
    inherited keys follow the new scenario, robot or set exactly as if resolved directly."""
    given = {"scenario": "payload", "plant": {"payload": {"mass": 3.0}}, "seed": 4}
    saved = _darc_written(tmp_path, given)
    assert "plant.payload.mass" in tomllib.loads(saved.read_text())["darc"]["given"]
    rebased, _ = resolve_config(saved, change)
    direct = {**given, **{k: v for k, v in change.items() if k != "controller"},
              "controller": change.get("controller", {})}
    assert rebased == resolve_config(None, direct)[0]
    assert rebased.plant.payload.mass == 3.0 and rebased.seed == 4


def test_a_new_trajectory_flag_rebases_the_inherited_duration(tmp_path: Path) -> None:
    """`-t helix` on a saved circle run: the circle's duration was inherited, so helix's own applies."""
    saved = _darc_written(tmp_path, {"scenario": "payload"})
    moved, _ = resolve_config(saved, {"trajectory": "helix"})
    assert moved == resolve_config(None, {"scenario": "payload", "trajectory": "helix"})[0]


def test_inherited_keys_follow_the_new_scenario_even_if_equal_to_it(tmp_path: Path) -> None:
    """A payload run rebased onto disturbance: inherited friction_scale (1.0 in both) stays 1.0, the
    inherited 3 kg payload becomes disturbance's none, and disturbance's wrench arrives."""
    saved = _darc_written(tmp_path, {"scenario": "payload"})
    cfg, _ = resolve_config(saved, {"scenario": "disturbance"})
    assert cfg.plant.friction_scale == 1.0 and cfg.plant.payload.mass == 0.0
    assert cfg.disturbance.kind == "random" and cfg.plant.viscous == tuple(UR5_VISCOUS)


def test_a_darc_written_config_edited_by_hand_keeps_the_edit(tmp_path: Path) -> None:
    """A value changed in a saved config.toml (not in its given list) differs from what darc resolved: it stays."""
    saved = _darc_written(tmp_path, {"scenario": "payload"})
    text = saved.read_text().replace("coulomb = [3.0, 3.0, 2.0, 0.8, 0.8, 0.8]",
                                     "coulomb = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]")
    assert "coulomb = [1.0" in text
    saved.write_text(text)
    cfg, _ = resolve_config(saved, {"scenario": "nominal"})
    assert cfg.plant.coulomb == (1.0,) * 6 and cfg.plant.viscous == (0.0,) * 6
    assert "plant.coulomb" in cfg.darc.given  # type: ignore[union-attr]


def test_a_resolved_config_handed_back_keeps_its_provenance() -> None:
    """`simulate(RunConfig)` re-resolves it to itself, [darc] table included (what the user gave stays known)."""
    from darc_cli.simulation import prepare

    cfg, _ = resolve_config(None, {"scenario": "payload", "seed": 3, "duration": 0.05})
    assert prepare(cfg).config == cfg and cfg.darc is not None
    assert cfg.darc.given == ("duration", "scenario", "seed")


@pytest.mark.process
def test_saved_run_config_rebased_by_the_cli(tmp_path: Path) -> None:
    """`--config RUN/config.toml -s nominal` / `-r ur10` / `-p payload` (README): inherited values follow the
    new scenario, robot or set; the seed and duration the user gave stay."""
    first = tmp_path / "first"
    assert _simulate(first, "-s", "payload", "--seed", "5", "--duration", "0.05").exit_code == 0
    (run,) = [p for p in first.iterdir() if p.is_dir()]
    saved = str(run / "config.toml")
    expected = {"-s": ("nominal", 0.0, [0.0] * 6, 22), "-r": ("ur10", 6.0, [4.0, 4.0, 2.0, 1.0, 1.0, 1.0], 22),
                "-p": ("payload", 3.0, UR5_VISCOUS, 10)}
    for flag, (value, mass, viscous, n_theta) in expected.items():
        out = tmp_path / flag
        result = _simulate(out, "--config", saved, flag, value)
        assert result.exit_code == 0, result.output
        written = _run_config(out)
        assert written["seed"] == 5 and written["duration"] == 0.05
        assert written["plant"]["payload"]["mass"] == mass and written["plant"]["viscous"] == viscous
        assert len(written["controller"]["gamma"]) == n_theta
        assert {"duration", "scenario", "seed"} <= set(written["darc"]["given"])


# --------------------------------------------------------------------------
# Strict types, non-finite and unphysical values in config and scenario files
# --------------------------------------------------------------------------

BAD_VALUES = [
    ("duration = true\n", "key 'duration' must be a number (got true)"),
    ('rate = "1000"\n', "key 'rate' must be a number (got '1000')"),
    ("seed = 1.5\n", "key 'seed' must be a whole number (got 1.5)"),
    ("seed = true\n", "key 'seed' must be a whole number"),
    ("[controller]\ngravity_compensation = 'yes'\n", "key 'controller.gravity_compensation' must be true or false"),
    ("[controller]\nK = [400, 400, 400, 20, 20, true]\n", "key 'controller.K[5]' must be a number (got true)"),
    ("robot = 5\n", "key 'robot' must be a string"),
    ("[plant]\nsubsteps = 2.0\n", "key 'plant.substeps' must be a whole number"),
    ("duration = nan\n", "key 'duration' must be a finite number"),
    ("duration = -1\n", "key 'duration' must be > 0 (got -1)"),
    ("rate = inf\n", "key 'rate' must be a finite number"),
    ("[plant.payload]\nmass = nan\n", "key 'plant.payload.mass' must be a finite number"),
    ("[plant.payload]\nmass = -1.0\n", "key 'plant.payload.mass' must be ≥ 0"),
    ("[plant]\nviscous = [1, 1, nan, 1, 1, 1]\n", "key 'plant.viscous[2]' must be a finite number"),
    ("[plant]\nfriction_scale = -1\n", "key 'plant.friction_scale' must be ≥ 0"),
    ("[plant]\nlink_scale = [1, 1, 1, 1, 1, inf]\n", "key 'plant.link_scale[5]' must be a finite number"),
    ("[sensing]\nvelocity_noise = nan\n", "key 'sensing.velocity_noise' must be a finite number"),
    ("[sensing]\nencoder_resolution = -1e-5\n", "key 'sensing.encoder_resolution' must be ≥ 0"),
    ("[disturbance]\nwrench = [1, 1, 1, 1, 1, inf]\n", "key 'disturbance.wrench[5]' must be a finite number"),
    ("controller = 5\n", "key 'controller' must be a table, not a value"),
    ("[controller]\nK = [1, 2]\n", "key 'controller.K' needs 6 values (got 2)"),
    ("[plant.payload]\ncom = [0, 0, 0, 0]\n", "key 'plant.payload.com' needs 3 values (got 4)"),
]


@pytest.mark.parametrize(("text", "needle"), BAD_VALUES)
def test_a_config_file_is_typed_strictly_and_finite(tmp_path: Path, text: str, needle: str) -> None:
    """Numbers are numbers (a bool or a string is not), whole numbers whole, every value finite and in range."""
    bad = _write(tmp_path / "C.toml", text)
    _refused(tmp_path / "runs", "--config", str(bad), needles=(f"{bad}: {needle}",))


@pytest.mark.parametrize(("text", "needle"), BAD_VALUES[:4] + BAD_VALUES[8:11])
def test_a_scenario_file_is_typed_strictly_and_finite(tmp_path: Path, text: str, needle: str) -> None:
    """A scenario given by path is held to the same rules, and its error names the scenario file."""
    bad = _write(tmp_path / "storm.toml", 'description = "x"\n' + text)
    _refused(tmp_path / "runs", "--scenario", str(bad), needles=(f"{bad}: {needle}",))


OVERFLOWS = [
    ("[plant]\nfriction_scale = 1e308\n", "plant.friction_scale = 1e+308 makes ur5's joint friction overflow"),
    ("[plant.payload]\nmass_fraction = 1e308\n", "payload mass inf kg"),
    ("[plant.payload]\nmass_fraction = 3.0\n", "payload mass 15 kg"),
    ("[plant]\nlink_scale = [1e308, 1, 1, 1, 1, 1]\n", "plant.link_scale[0] = 1e+308 makes link 1's inertial"),
    ("[plant.payload]\nmass = 1.0\ncom = [0, 1e200, 0]\n", "has inertial parameters that overflow to inf"),
    ("rate = 1e-300\n", "rate = 1e-300 Hz is outside the control rates"),
    ("rate = 3e300\n", "rate = 3e+300 Hz is outside the control rates"),
]


@pytest.mark.parametrize(("text", "needle"), OVERFLOWS)
def test_values_that_overflow_while_resolving_are_refused(tmp_path: Path, text: str, needle: str) -> None:
    """A friction scale × friction or a fraction × rated payload that overflows (or exceeds it) is refused,
    never written as inf; rates whose period is not a number are refused before anything divides by them."""
    bad = _write(tmp_path / "C.toml", text)
    _refused(tmp_path / "runs", "--config", str(bad), needles=(needle,))


@pytest.mark.parametrize("rate", ["1e-300", "1e300", "0", "nan", "-5", "0.3"])
def test_a_control_rate_flag_that_cannot_be_run_is_one_line(tmp_path: Path, rate: str) -> None:
    """`--rate` 1e-300, 1e300, 0, NaN, negative, sub-hertz: one line naming --rate."""
    _refused(tmp_path / "runs", "--rate", rate, needles=("--rate",))


@pytest.mark.parametrize("offset", ["[0, 0, 0, 0, 0, 7.0]", "[-9, 0, 0, 0, 0, 0]", "[0, 0, 1e300, 0, 0, 0]"])
@pytest.mark.process
def test_a_start_outside_the_joint_limits_is_refused_before_a_folder(tmp_path: Path, offset: str) -> None:
    """plant.initial_offset that puts q(0) past a joint limit: one line, exit 2, no run folder."""
    bad = _write(tmp_path / "C.toml", f"[plant]\ninitial_offset = {offset}\n")
    _refused(tmp_path / "runs", "--config", str(bad), needles=("plant.initial_offset[", "outside joint"))


# --------------------------------------------------------------------------
# Files that are not UTF-8 text, carry a BOM, or are directories
# --------------------------------------------------------------------------

@pytest.mark.parametrize("raw", [b"duration = 1.0\n# caf\xe9\n", b"\xff\xfed\x00u\x00", b'robot = "ur5\x80"\n'])
def test_a_config_that_is_not_utf8_is_named(tmp_path: Path, raw: bytes) -> None:
    """Latin-1 bytes, UTF-16, a stray byte: '<file> is not UTF-8 text', one line."""
    bad = tmp_path / "C.toml"
    bad.write_bytes(raw)
    _refused(tmp_path / "runs", "--config", str(bad), needles=(str(bad), "not UTF-8 text"))


def test_a_scenario_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    """A scenario file with a Latin-1 byte is named as not UTF-8."""
    bad = tmp_path / "storm.toml"
    bad.write_bytes(b'description = "temp\xeate"\n')
    _refused(tmp_path / "runs", "-s", str(bad), needles=("scenario file", "not UTF-8 text"))


def test_a_utf8_bom_is_accepted_in_config_and_scenario(tmp_path: Path) -> None:
    """An editor's byte-order mark before the first key is not an error."""
    config = tmp_path / "C.toml"
    config.write_bytes(b"\xef\xbb\xbfseed = 3\n")
    scenario = tmp_path / "s.toml"
    scenario.write_bytes(b"\xef\xbb\xbf" + (ROOT / "scenarios" / "payload.toml").read_bytes())
    cfg, _ = resolve_config(config, {"scenario": str(scenario)})
    assert cfg.seed == 3 and cfg.plant.payload.mass == 3.0


@pytest.mark.parametrize("flag", ["--config", "--scenario"])
def test_a_directory_given_for_a_toml_file_is_a_directory(tmp_path: Path, flag: str) -> None:
    """`--config DIR` or `-s DIR.toml`: 'is a directory', not 'does not exist'."""
    folder = tmp_path / "cfg.toml"
    folder.mkdir()
    _refused(tmp_path / "runs", flag, str(folder), needles=(str(folder), "is a directory"))


# --------------------------------------------------------------------------
# Empty names and flag errors in the user's words
# --------------------------------------------------------------------------

@pytest.mark.parametrize(("args", "needle"), [
    (["-r", ""], "empty robot name"),
    (["-c", ""], "empty controller name (--controller '')"),
    (["-s", ""], "empty scenario name"),
    (["-p", ""], "empty parameter set name (--parameters '')"),
    (["-t", ""], "empty trajectory name (--trajectory '')"),
    (["--urdf", "", "--ee-frame", "tool0"], "empty URDF path (--urdf '')"),
    (["--urdf", str(ROOT / "robots" / "puma560.urdf"), "--ee-frame", ""], "empty EE frame name (--ee-frame '')"),
    (["--config", ""], "empty config path"),
])
def test_an_empty_name_is_called_empty(tmp_path: Path, args: list[str], needle: str) -> None:
    """`-r ''` and its family: 'empty … name', not an unknown name or a folder."""
    _refused(tmp_path / "runs", *args, needles=(needle,))


@pytest.mark.parametrize(("args", "needle"), [
    (["--duration", "-1"], "error: --duration must be > 0 (got -1)"),
    (["--duration", "nan"], "error: --duration must be a finite number (got nan)"),
    (["--rate", "0"], "error: --rate must be > 0 (got 0)"),
    (["--rate", "3000"], "error: --rate 3000 Hz has a period of"),
    (["--seed", "-4"], "error: --seed must be ≥ 0 (got -4)"),
    (["--controller", "lqr"], "error: --controller: unknown controller 'lqr'"),
    (["--duration", "0.001"], "error: --duration 0.001 s is less than two control periods"),
])
def test_a_flags_error_names_the_flag(tmp_path: Path, args: list[str], needle: str) -> None:
    """A flag's error names the flag and the value given, not 'config: field …'."""
    _refused(tmp_path / "runs", *args, needles=(needle,))


def test_a_files_error_names_the_file_and_the_key(tmp_path: Path) -> None:
    """The same mistake in a file names the file and the key (not the flag)."""
    bad = _write(tmp_path / "C.toml", "[plant]\nsubsteps = 3\n")
    _refused(tmp_path / "runs", "--config", str(bad), needles=(f"{bad}: plant.substeps = 3 does not divide",))
    bad = _write(tmp_path / "D.toml", "rate = 3000\n")
    _refused(tmp_path / "runs", "--config", str(bad), needles=(f"{bad}: rate = 3000 Hz has a period",))
    bad = _write(tmp_path / "E.toml", "[controller]\nparameters = 'payload'\n"
                                      "theta_nominal = [8.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n")
    _refused(tmp_path / "runs", "--config", str(bad), needles=(f"{bad}: theta_nominal[0] = 8 is outside",))
