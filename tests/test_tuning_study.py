"""`darc tune run`: a tiny study end to end, the same trials on any worker count, resume, budgets, fragments."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.tuning.study import POLISH_SIGMA, polished
from tests.tuning_helpers import HOLDOUT, TINY, write_spec

runner = CliRunner()

_KEYS = ("number", "param.K.pos", "param.K.rot", "param.Lambda", "objective", "budget.noise", "budget.robust")


def _tune(spec: Path, out: Path, *args: str) -> tuple[int, str]:
    result = runner.invoke(app, ["tune", "run", str(spec), "--out", str(out), "-q", *args])
    return result.exit_code, result.output


def _trials(out: Path) -> list[dict]:
    return sorted(pq.read_table(out / "trials.parquet").to_pylist(), key=lambda r: r["number"])


@pytest.fixture(scope="module")
def inline_study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("tune")
    out = tmp / "out"
    code, output = _tune(write_spec(tmp, TINY + HOLDOUT), out, "--backend", "inline")
    assert code == 0, output
    return out


def test_tiny_study_writes_trials_fragment_report_and_holdout(inline_study: Path) -> None:
    """4 trials (trial 0 the exact defaults), every budget term per trial, a fragment, report.md/html, holdout."""
    rows = _trials(inline_study)
    assert [r["number"] for r in rows] == [0, 1, 2, 3] and all(r["state"] == "COMPLETE" for r in rows)
    assert rows[0]["defaults"] == "exact" and json.loads(rows[0]["gains"])["K"] == [400.0] * 3 + [20.0] * 3
    for r in rows:
        assert r["budget.noise"] > 0 and r["budget.robust"] > 0 and r["budget.saturation"] is not None
        assert r["status"] in ("feasible", "infeasible")
    assert (inline_study / "pd@ur5.toml").is_file()
    report = (inline_study / "report.md").read_text()
    assert "## Best gains" in report and "binds" in report and "## Held-out cells" in report
    assert "ur5 · payload · circle" in report and (inline_study / "report.html").stat().st_size > 1000
    stats = json.loads((inline_study / "holdout.json").read_text())
    assert stats["cells"]["ur5 · payload · circle"]["tuned_vs_default"]["pd"]["n"] == 2


def test_fragment_reproduces_the_best_trial_through_darc_simulate(inline_study: Path, tmp_path: Path) -> None:
    """`darc simulate --config <controller>@<robot>.toml` on the training cell gives the best trial's position RMS."""
    best = min((r for r in _trials(inline_study) if r["feasible"]), key=lambda r: r["objective"])
    result = runner.invoke(app, ["simulate", "--config", str(inline_study / "pd@ur5.toml"), "-s", "payload",
                                 "--seed", "1", "--duration", "0.3", "--out", str(tmp_path), "--no-rrd", "-q"])
    assert result.exit_code == 0, result.output
    summary = json.loads(next(tmp_path.glob("*/summary.json")).read_text())
    assert summary["controller"] == "pd"
    assert summary["metrics"]["position_rms_mm"] == best["objective"]


def test_report_command_rewrites_the_report(inline_study: Path) -> None:
    """`darc tune report FOLDER` writes report.md and report.html again; a folder that is none is one line."""
    (inline_study / "report.md").unlink()
    result = runner.invoke(app, ["tune", "report", str(inline_study)])
    assert result.exit_code == 0 and (inline_study / "report.md").is_file(), result.output
    bad = runner.invoke(app, ["tune", "report", str(inline_study / "figures")])
    assert bad.exit_code == 2 and "not a tune folder" in bad.output


@pytest.mark.process
@pytest.mark.parametrize("backend", ["process", "ray"])
def test_two_workers_give_the_same_trials(inline_study: Path, tmp_path: Path, backend: str) -> None:
    """Same spec and seed on 2 process workers or a local Ray with 2 actors: trial for trial the same parameters,
    objectives and terms as 1 inline worker."""
    if backend == "ray":
        ray = pytest.importorskip("ray")
        assert not ray.is_initialized()
    out = tmp_path / "out"
    code, output = _tune(write_spec(tmp_path), out, "--workers", "2", "--backend", backend)
    assert code == 0, output
    if backend == "ray":
        assert not ray.is_initialized()  # the pool shut down the Ray it started
    assert [[r[k] for k in _KEYS] for r in _trials(out)] == [[r[k] for k in _KEYS] for r in _trials(inline_study)]


def test_resume_continues_the_same_study_and_refuses_another_spec(tmp_path: Path) -> None:
    """A second run needs --resume; with more trials it keeps the first ones and adds; another seed is refused."""
    out = tmp_path / "out"
    spec = write_spec(tmp_path, TINY.replace("trials = 4", "trials = 2"))
    assert _tune(spec, out, "--backend", "inline")[0] == 0
    first = _trials(out)
    code, output = _tune(spec, out, "--backend", "inline")
    assert code == 2 and "--resume" in output and len(output.strip().splitlines()) == 1
    more = write_spec(tmp_path, TINY, "more.toml")
    code, output = _tune(more, out, "--backend", "inline", "--resume")
    assert code == 0, output
    rows = _trials(out)
    assert len(rows) == 4 and [[r[k] for k in _KEYS] for r in rows[:2]] == [[r[k] for k in _KEYS] for r in first]
    other = write_spec(tmp_path, TINY.replace("seed = 7", "seed = 8"), "other.toml")
    code, output = _tune(other, out, "--backend", "inline", "--resume")
    assert code == 2 and "another spec (seed: 7 in the study, 8 now)" in output, output


def test_a_budget_breach_is_an_infeasible_trial_never_the_best(tmp_path: Path) -> None:
    """Gains above the defaults under a tight noise budget: over-budget trials are infeasible with the reason."""
    text = TINY.replace("noise_multiple = 3.0", "noise_multiple = 1.05").replace(
        "K = { low = [200.0, 10.0], high = [1600.0, 80.0] }", "K = { low = [400.0, 20.0], high = [6400.0, 320.0] }")
    out = tmp_path / "out"
    code, output = _tune(write_spec(tmp_path, text), out, "--backend", "inline")
    assert code == 0, output
    rows = _trials(out)
    bad = [r for r in rows if not r["feasible"]]
    assert bad and all("noise" in r["reason"] and r["constraint.noise"] > 0 for r in bad)
    assert all(r["budget.noise"] <= 1.05 for r in rows if r["feasible"])


def test_a_budget_no_default_meets_is_refused_before_any_trial(tmp_path: Path) -> None:
    """Torque rate ≤ 0.5× the default PD's: no default meets it in the cell; one line naming cell and term."""
    out = tmp_path / "out"
    code, output = _tune(write_spec(tmp_path, TINY.replace("noise_multiple = 3.0", "noise_multiple = 0.5")), out,
                         "--backend", "inline")
    assert code == 2, output
    assert "ur5 · payload · circle · seed 1" in output and "noise budget" in output
    assert len(output.strip().splitlines()) == 1 and not out.exists()


def test_a_diverging_run_is_an_infeasible_trial_with_its_reason(tmp_path: Path) -> None:
    """Gains that blow the run up: the trial is infeasible with the run's stop reason, the study goes on."""
    text = TINY.replace("K = { low = [200.0, 10.0], high = [1600.0, 80.0] }",
                        "K = { low = [1.0e7, 1.0e6], high = [1.0e8, 1.0e7] }").replace(
        "duration = 0.3", 'duration = 0.3\n"plant.saturation" = false', 1)
    out = tmp_path / "out"
    code, output = _tune(write_spec(tmp_path, text), out, "--backend", "inline")
    assert code == 0, output
    rows = _trials(out)
    assert len(rows) == 4 and all(not r["feasible"] and r["constraint.failed"] == 1.0 for r in rows[1:])
    assert all("diverged" in r["reason"] or "not finite" in r["reason"] for r in rows[1:]), rows[1]["reason"]


def test_check_defaults_false_runs_a_budget_no_default_meets(tmp_path: Path) -> None:
    """check_defaults = false: the budget no default meets is not refused; trial 0 (the defaults) is infeasible."""
    text = TINY.replace("noise_multiple = 3.0", "noise_multiple = 0.5").replace(
        "trials = 4", "trials = 1\ncheck_defaults = false")
    out = tmp_path / "out"
    code, output = _tune(write_spec(tmp_path, text), out, "--backend", "inline")
    assert code == 0, output
    rows = _trials(out)
    assert len(rows) == 1 and not rows[0]["feasible"] and "noise" in rows[0]["reason"]


def test_budget_reference_runs_the_noise_reference_with_its_keys(tmp_path: Path) -> None:
    """budget.reference = { plant.friction_scale = 0 }: the default PD reference runs frictionless, another unit."""
    plain, other = tmp_path / "plain", tmp_path / "other"
    one = TINY.replace("trials = 4", "trials = 1")
    assert _tune(write_spec(tmp_path, one), plain, "--backend", "inline")[0] == 0
    text = one + 'reference = { "plant.friction_scale" = 0.0 }\n'
    code, output = _tune(write_spec(tmp_path, text, "ref.toml"), other, "--backend", "inline")
    assert code == 0, output
    a, b = (json.loads((d / "defaults.json").read_text())["reference_torque_rate_rms"] for d in (plain, other))
    assert a.keys() == b.keys() and all(a[k] != b[k] for k in a)
    assert _trials(plain)[0]["position_rms_mm"] == _trials(other)[0]["position_rms_mm"]  # the trial runs as before


def test_delay_margin_is_a_second_objective_with_a_pareto_front(tmp_path: Path) -> None:
    """objective.delay_margin: two directions, each feasible trial's margin one of the delays tried, a Pareto table."""
    import optuna

    text = TINY.replace("trials = 4", "trials = 3") + "\n[objective]\ndelay_margin = [0.002, 0.004, 0.008]\n"
    out = tmp_path / "out"
    code, output = _tune(write_spec(tmp_path, text), out, "--backend", "inline")
    assert code == 0, output
    rows = _trials(out)
    assert len(rows) == 3 and all(r["delay_margin_s"] in (0.0, 0.002, 0.004, 0.008) for r in rows)
    assert all(r["delay_margin_s"] == 0.0 for r in rows if not r["feasible"])
    study = optuna.load_study(study_name="pd@ur5", storage=f"sqlite:///{out / 'study.db'}")
    assert [d.name for d in study.directions] == ["MINIMIZE", "MAXIMIZE"]
    report = (out / "report.md").read_text()
    assert "## Pareto fronts" in report and "delay margin (ms)" in report


def test_delay_margin_needs_increasing_delays_and_no_cmaes(tmp_path: Path) -> None:
    """delay_margin [0.004, 0.002] or with sampler = "cmaes": one line, exit 2, no folder."""
    for head, margin, expected in (('sampler = "tpe"', "[0.004, 0.002]", "increasing order"),
                                   ('sampler = "cmaes"', "[0.002]", "CMA-ES optimizes one")):
        text = TINY.replace('sampler = "tpe"', head) + f"\n[objective]\ndelay_margin = {margin}\n"
        out = tmp_path / "out"
        code, output = _tune(write_spec(tmp_path, text), out, "--backend", "inline")
        assert code == 2 and expected in output and len(output.strip().splitlines()) == 1, output
        assert not out.exists()


def test_polish_moves_only_the_last_share_of_trials_to_near_the_best(tmp_path: Path) -> None:
    """polish = 0.25 of 8 trials: trials 0–5 are the spec's without polish, trials 6 and 7 are each a step of a few
    POLISH_SIGMA of the log range from a feasible trial told before them."""
    text = TINY.replace("trials = 4", "trials = 8\nstartup_trials = 2")
    plain, polished = tmp_path / "plain", tmp_path / "polished"
    assert _tune(write_spec(tmp_path, text, "plain.toml"), plain, "--backend", "inline")[0] == 0
    polish = text.replace("trials = 8", "trials = 8\npolish = 0.25")
    assert _tune(write_spec(tmp_path, polish, "p.toml"), polished, "--backend", "inline")[0] == 0
    a, b = _trials(plain), _trials(polished)
    assert [[r[k] for k in _KEYS] for r in a[:6]] == [[r[k] for k in _KEYS] for r in b[:6]]
    spans = {"param.K.pos": (200.0, 1600.0), "param.K.rot": (10.0, 80.0), "param.Lambda": (20.0, 160.0)}
    for trial, unpolished in zip(b[6:], a[6:], strict=True):
        assert [trial[k] for k in spans] != [unpolished[k] for k in spans]
        near = [r for r in b[:4] if r["feasible"] and all(
            abs(math.log(trial[k] / r[k])) <= 4 * POLISH_SIGMA * math.log(hi / lo) for k, (lo, hi) in spans.items())]
        assert near, f"trial {trial['number']} is near no feasible trial told before it"


def test_polished_points_stay_in_range_and_follow_the_seed() -> None:
    """A polish step is seeded (same seed, same point), stays inside every range, and moves a log-scale parameter by
    a normal step of POLISH_SIGMA of its log range (the spread over many seeds)."""
    from optuna.distributions import FloatDistribution

    space = {"K": FloatDistribution(100.0, 4800.0, log=True), "k": FloatDistribution(0.0, 1.0)}
    best = {"K": 4700.0, "k": 0.5}
    points = [polished(best, space, seed) for seed in range(400)]
    assert polished(best, space, 3) == points[3]
    assert all(100.0 <= p["K"] <= 4800.0 and 0.0 <= p["k"] <= 1.0 for p in points)
    assert any(p["K"] == 4800.0 for p in points)  # clipped at the range's end, not outside
    steps = [p["k"] - 0.5 for p in points]
    spread = (sum(x * x for x in steps) / len(steps)) ** 0.5
    assert abs(spread - POLISH_SIGMA) < 0.2 * POLISH_SIGMA
