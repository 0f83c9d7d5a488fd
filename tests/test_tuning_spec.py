"""Tuning specs: every bad input is one line naming the key, exit 2, before any run and with no folder."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.schema import parse_toml
from darc_cli.tuning.space import default_params, gains_of
from darc_cli.tuning.spec import parse_tune_spec, spec_difference, study_defining
from tests.tuning_helpers import TINY, write_spec

runner = CliRunner()

_K = 'K = { low = [200.0, 10.0], high = [1600.0, 80.0] }'


@pytest.mark.parametrize(("old", "new", "expected"), [
    (_K, 'K = { low = 100.0, high = 100.0 }', "range [100, 100] is empty or inverted"),
    (_K, 'K = { low = 900.0, high = 100.0 }', "range [900, 100] is empty or inverted"),
    (_K, 'K = { low = -1.0, high = 100.0, scale = "linear" }', "K must be positive definite"),
    (_K, 'K = { low = 0.0, high = 100.0, scale = "linear" }', "K must be positive definite"),
    (_K, 'K = { low = 10.0, high = 100.0, scale = "cubic" }', "controllers.pd.K.scale"),
    (_K, 'K = { low = 10.0, high = 100.0, structure = "diagonal" }', "controllers.pd.K.structure"),
    (_K, 'K = { low = [1.0, 2.0, 3.0], high = 100.0 }', "has 3 values; structure 'position-orientation' searches 2"),
    (_K, 'Lamda = { low = 10.0, high = 100.0 }', "did you mean 'Lambda'"),
    (_K, 'epsilon = { low = 1.0, high = 10.0 }', "'epsilon' is not a gain pd reads"),
    ("[controllers.pd]", "[controllers.pdd]", "controllers.pdd"),
    ('sampler = "tpe"', 'sampler = "grid"', "key 'sampler'"),
    ("trials = 4", "trials = 0", "key 'trials'"),
    ("trials = 4", "trials = 4\nstartup_trials = 0", "key 'startup_trials'"),
    ("trials = 4", "trials = 4\npolish = 1.5", "key 'polish'"),
    ("trials = 4", "trials = 4\npolish = 0.0", "key 'polish'"),
    ("trials = 4", 'trials = 4\npolish = "some"', "key 'polish'"),
    ("noise_multiple = 3.0", "noise_multiple = -1.0", "key 'budget.noise_multiple'"),
    ('scenario = ["payload"]', 'scenario = ["payload"]\n"controller.kind" = ["pd"]', "the controller is what is tuned"),
    ('scenario = ["payload"]', 'scenario = ["payload"]\n"plant.actuation_delay" = 0.003', "below training cell"),
    ("robust_multiple = 5.0", 'robust_multiple = 5.0\nreference = { "controller.kind" = "darc" }', "budget.reference"),
    ("robust_multiple = 5.0", 'robust_multiple = 5.0\nreference = { "plant.elasticty" = 1 }', "(budget.reference)"),
])
def test_bad_spec_is_one_line_exit_2_and_no_folder(tmp_path: Path, old: str, new: str, expected: str) -> None:
    """Empty, inverted or non-positive ranges, unknown scale/structure/gain/controller: one line, exit 2."""
    assert old in TINY
    out = tmp_path / "out"
    result = runner.invoke(app, ["tune", "run", str(write_spec(tmp_path, TINY.replace(old, new, 1))),
                                 "--backend", "inline", "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert expected in result.output, result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1
    assert not out.exists()


def test_log_scale_needs_a_positive_low_even_where_zero_is_a_gain() -> None:
    """δ_d may be 0, but not on a log scale; a k_e searched as a six-vector is refused."""
    base = parse_toml(TINY, "t")
    for gains, expected in (({"delta_d": {"low": 0.0, "high": 5.0}}, "on a log scale"),
                            ({"k_e": {"low": 1.0, "high": 5.0}}, "k_e is one number")):
        with pytest.raises(DarcError, match=expected):
            parse_tune_spec(base | {"controllers": {"darc": gains}}, "t")
    parse_tune_spec(base | {"controllers": {"darc": {"delta_d": {"low": 0.0, "high": 5.0, "scale": "linear"}}}}, "t")


def test_training_cell_that_does_not_resolve_is_refused_before_any_run(tmp_path: Path) -> None:
    """A scenario that does not exist in [[train]]: one line naming the block, exit 2, nothing written."""
    out = tmp_path / "out"
    spec = write_spec(tmp_path, TINY.replace('scenario = ["payload"]', 'scenario = ["paylod"]'))
    result = runner.invoke(app, ["tune", "run", str(spec), "--backend", "inline", "--out", str(out)])
    assert result.exit_code == 2 and "[train][0]" in result.output and "paylod" in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and not out.exists()


def test_structures_map_gains_both_ways() -> None:
    """position-orientation is two numbers for rows 1–3 and 4–6; scalar one for all; defaults round-trip exactly."""
    spec = parse_tune_spec(parse_toml(TINY, "t"), "t")
    gains = spec.controllers["pd"]
    out = gains_of({"K.pos": 400.0, "K.rot": 20.0, "Lambda": 40.0}, gains)
    assert out == {"K": [400.0] * 3 + [20.0] * 3, "Lambda": [40.0] * 6}
    params, exact = default_params(out, gains)
    assert exact and gains_of(params, gains) == out
    params, exact = default_params({"K": [400.0] * 3 + [2.0] * 3, "Lambda": [40.0] * 6}, gains)
    assert not exact and params["K.rot"] == 10.0  # clipped into the range


def test_spec_difference_names_the_key() -> None:
    """Two specs that would sample differently differ at a named key; trials and holdout do not count."""
    a = parse_tune_spec(parse_toml(TINY, "t"), "t")
    b = parse_tune_spec(parse_toml(TINY.replace("seed = 7", "seed = 8").replace("trials = 4", "trials = 9"), "t"), "t")
    assert spec_difference(study_defining(a), study_defining(b)) == "seed: 7 in the study, 8 now"
    c = parse_tune_spec(parse_toml(TINY.replace("trials = 4", "trials = 9"), "t"), "t")
    assert spec_difference(study_defining(a), study_defining(c)) is None


def test_robust_delay_replaces_the_cells_own_and_zero_keeps_it() -> None:
    """The variant's delay is the budget's (not added to the cell's); robust_delay = 0 keeps the cell's own."""
    import tomllib

    from darc_cli.config import RunConfig
    from darc_cli.tuning.cells import cell_task, expand_cells

    spec = parse_tune_spec(parse_toml(TINY.replace('scenario = ["payload"]', 'scenario = ["unmodelled"]'), "t"), "t")
    cell = expand_cells(spec.train, "t", "train")[0]
    for delay, expected in ((0.004, 0.004), (0.0, 0.002)):
        budget = spec.budget.model_copy(update={"robust_delay": delay, "robust_velocity_cutoff": 50.0})
        cfg = RunConfig.model_validate(tomllib.loads(cell_task(cell, "pd", {}, budget).config_toml))
        assert cfg.plant.actuation_delay == expected and cfg.sensing.velocity_cutoff == 50.0


def test_shipped_unmodelled_spec_parses_with_ranges_below_the_defaults() -> None:
    """tuning/unmodelled.toml: 7 controllers on ur5, the unmodelled scenario, every range reaching ≤ ¼ the default."""
    from darc_cli.tuning.spec import load_tune_spec
    from darc_cli.tuning.study import plans

    spec = load_tune_spec(Path(__file__).parent.parent / "tuning" / "unmodelled.toml")
    cells, studies = plans(spec)
    assert [c.label for c in cells] == ["ur5 · unmodelled · circle · seed 1 · 3 s"]
    assert len(studies) == 7 and {s.robot for s in studies} == {"ur5"}
    for plan in studies:
        for gain, search in plan.gains.items():
            default = plan.defaults[gain]
            rows = [default] if gain in ("k_e", "gamma_scale") else [default[0], default[3]]
            for (low, high), value in zip(search.bounds(), rows, strict=True):
                assert low <= value / 4 and value <= high, (plan.name, gain)


def test_unset_reference_and_check_defaults_leave_the_study_hash_alone() -> None:
    """budget.reference (unset) and check_defaults are not in the study-defining part; a set reference is."""
    spec = parse_tune_spec(parse_toml(TINY, "t"), "t")
    defining = study_defining(spec)
    assert "reference" not in defining["budget"] and "check_defaults" not in defining
    with_ref = parse_tune_spec(parse_toml(TINY + 'reference = { "plant.elasticity.enabled" = false }\n', "t"), "t")
    assert spec_difference(defining, study_defining(with_ref)).startswith("budget.reference.plant.elasticity.enabled")


def test_a_delay_margin_delay_below_the_cells_own_is_refused(tmp_path: Path) -> None:
    """A cell with 3 ms of its own and delay_margin = [0.002, 0.004]: one line naming objective.delay_margin."""
    text = TINY.replace('scenario = ["payload"]', 'scenario = ["payload"]\n"plant.actuation_delay" = 0.003').replace(
        "robust_delay = 0.002", "robust_delay = 0.004") + "\n[objective]\ndelay_margin = [0.002, 0.004]\n"
    out = tmp_path / "out"
    result = runner.invoke(app, ["tune", "run", str(write_spec(tmp_path, text)), "--backend", "inline", "--out",
                                 str(out)])
    assert result.exit_code == 2 and "objective.delay_margin = 0.002 s is below training cell" in result.output
    assert len(result.output.strip().splitlines()) == 1 and not out.exists()



def test_gamma_scale_is_one_multiplier_of_the_robots_default_gamma() -> None:
    """gamma_scale: allowed for the adaptive laws only, one number; a run gets scale × the robot's Γ, shape kept."""
    from darc_cli.config import resolve_config
    from darc_cli.tuning.cells import cell_task
    from darc_cli.tuning.study import plans

    text = TINY.replace("[controllers.pd]", '[controllers.darc]\ngamma_scale = { low = 0.1, high = 10.0, structure = '
                        '"scalar" }\n\n[controllers.pd]')
    spec = parse_tune_spec(parse_toml(text, "t"), "t")
    _, studies = plans(spec)
    darc = next(p for p in studies if p.controller == "darc")
    assert darc.defaults["gamma_scale"] == 1.0
    task = cell_task(darc.cells[0], "darc", {"gamma_scale": 0.5})
    default = resolve_config(None, {"robot": darc.robot, "controller": {"kind": "darc"}})[0].controller.gamma
    assert f"gamma = [{', '.join(repr(0.5 * g) for g in default)}]" in task.config_toml
    bad = TINY.replace("K = {", 'gamma_scale = { low = 0.1, high = 10.0, structure = "scalar" }\nK = {', 1)
    with pytest.raises(DarcError, match="gamma_scale"):
        parse_tune_spec(parse_toml(bad, "t"), "t")  # pd adapts nothing: no Γ to scale
