"""`darc tune check`: a plain random search of 4× the trials, same space and budget, against the tuned value."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.tuning.check import check_rows
from darc_cli.tuning.spec import parse_tune_spec, random_defining, study_defining
from tests.tuning_helpers import TINY, write_spec

runner = CliRunner()

#: one gain (K as one number, in the range where the noise budget holds: above ≈ 250 the wrist rows go
#: unstable), one cell, no robustness variant: a 1-D space a TPE of 8 trials converges on (seeds 3–8:
#: random / tuned 1.004–1.067)
LINE = """name = "line"
sampler = "tpe"
seed = 3
trials = 8
batch = 2

[controllers.pd]
K = { low = 60.0, high = 200.0, structure = "scalar" }

[[train]]
robot = "ur5"
scenario = ["payload"]
seed = [1]
duration = 0.2

[budget]
noise_multiple = 3.0
robust_delay = 0.0
"""


def _run(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, ["tune", *args])
    return result.exit_code, result.output


def _best(rows: list[dict]) -> float:
    return min(r["objective"] for r in rows if r["feasible"])


@pytest.fixture(scope="module")
def checked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    tmp = tmp_path_factory.mktemp("check")
    out = tmp / "out"
    code, output = _run("run", str(write_spec(tmp, LINE)), "--out", str(out), "-q", "--backend", "inline")
    assert code == 0, output
    code, output = _run("check", str(out), "-q", "--backend", "inline")
    return out, code, output


def test_random_search_of_4x_the_trials_finds_nothing_5_percent_better(checked: tuple[Path, int, str]) -> None:
    """1-D space: 32 random trials under the same budget are not better than the 8-trial TPE best by > 5 %."""
    out, code, output = checked
    assert code == 0, output
    tuned = pq.read_table(out / "trials.parquet").to_pylist()
    random = pq.read_table(out / "random.parquet").to_pylist()
    assert len(tuned) == 8 and len(random) == 32 and all(r["state"] == "COMPLETE" for r in random)
    assert {r["study"] for r in random} == {"pd@ur5/random"} and {r["study"] for r in tuned} == {"pd@ur5"}
    assert len({r["param.K"] for r in random}) == 32  # a real search: 32 distinct points
    assert _best(random) >= 0.95 * _best(tuned)
    verdict = json.loads((out / "check.json").read_text())["studies"]["pd@ur5"]
    assert verdict["within"] and verdict["ratio"] == _best(random) / _best(tuned)
    assert "random / tuned" in output and "ok" in output


def test_the_check_is_in_the_report_and_not_in_the_tuned_outputs(checked: tuple[Path, int, str]) -> None:
    """report.md gets a "Search check" table; the random studies make no fragment and no trials.parquet row."""
    out, _, _ = checked
    report = (out / "report.md").read_text()
    assert "## Search check" in report and "| pd@ur5 |" in report.split("## Search check")[1]
    assert "Search check" in (out / "report.html").read_text()
    assert sorted(p.name for p in out.glob("*.toml")) == ["pd@ur5.toml"]
    code, _ = _run("report", str(out))
    assert code == 0 and "## Search check" in (out / "report.md").read_text()


def test_a_second_check_continues_and_adds_nothing(checked: tuple[Path, int, str]) -> None:
    """The random studies live in study.db: checking again reaches 4× already and tells no new trial."""
    out, _, _ = checked
    before = pq.read_table(out / "random.parquet").to_pylist()
    code, output = _run("check", str(out), "-q", "--backend", "inline")
    assert code == 0, output
    assert json.loads((out / "check.json").read_text())["told"] == 0
    assert pq.read_table(out / "random.parquet").to_pylist() == before


def test_defaults_alone_are_beaten_and_the_check_says_so_with_exit_1(tmp_path: Path) -> None:
    """A 1-trial 'study' (its defaults, K at the range's bottom) loses to random: exit 1, said in the report."""
    text = LINE.replace("trials = 8", "trials = 1").replace("low = 60.0", "low = 100.0")
    out = tmp_path / "out"
    code, output = _run("run", str(write_spec(tmp_path, text)), "--out", str(out), "-q", "--backend", "inline")
    assert code == 0, output
    code, output = _run("check", str(out), "-q", "--backend", "inline")
    verdict = json.loads((out / "check.json").read_text())["studies"]["pd@ur5"]
    assert code == 1 and "beats the tuned value by more than 5%" in output and "pd@ur5" in output
    assert not verdict["within"] and verdict["ratio"] < 0.95 and verdict["random_trials"] == 4
    assert "no: beaten" in (out / "report.md").read_text()


def test_a_folder_that_is_no_tune_folder_is_one_line(tmp_path: Path) -> None:
    """`darc tune check` on a folder without study.db / spec.json: one line, exit 2, nothing written."""
    code, output = _run("check", str(tmp_path), "--backend", "inline")
    assert code == 2 and "is not a tune folder" in output and len(output.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_a_random_sampler_spec_resumed_gives_the_trials_of_one_run(tmp_path: Path) -> None:
    """sampler = "random": 2 trials then --resume to 4 are the 4 trials of one run (no point asked twice)."""
    text = TINY.replace('sampler = "tpe"', 'sampler = "random"')
    one, two = tmp_path / "one", tmp_path / "two"
    assert _run("run", str(write_spec(tmp_path, text)), "--out", str(one), "-q", "--backend", "inline")[0] == 0
    short = write_spec(tmp_path, text.replace("trials = 4", "trials = 2"), "short.toml")
    assert _run("run", str(short), "--out", str(two), "-q", "--backend", "inline")[0] == 0
    code, output = _run("run", str(write_spec(tmp_path, text)), "--out", str(two), "-q", "--backend", "inline",
                        "--resume")
    assert code == 0, output
    keys = ("number", "param.K.pos", "param.K.rot", "param.Lambda", "objective")
    rows = [sorted(pq.read_table(d / "trials.parquet").to_pylist(), key=lambda r: r["number"]) for d in (one, two)]
    assert [[r[k] for k in keys] for r in rows[0]] == [[r[k] for k in keys] for r in rows[1]]
    assert len({r["param.K.pos"] for r in rows[0]}) == 4


def test_check_rows_verdicts() -> None:
    """random / tuned < 0.95 is beaten; ≥ 0.95 holds; no feasible tuned trial holds only if random has none."""
    def rows(study: str, values: list[float | None]) -> list[dict]:
        return [{"study": study, "number": i, "state": "COMPLETE", "feasible": v is not None, "objective": v}
                for i, v in enumerate(values)]

    tuned = rows("a@ur5", [2.0, 1.0]) + rows("b@ur5", [1.0]) + rows("c@ur5", [None]) + rows("d@ur5", [None])
    random = rows("a@ur5/random", [0.96, 3.0]) + rows("b@ur5/random", [0.94]) + rows("c@ur5/random", [None]) \
        + rows("d@ur5/random", [5.0])
    out = check_rows(tuned, random, 0.05)
    assert out["a@ur5"]["within"] and out["a@ur5"]["ratio"] == 0.96 and out["a@ur5"]["tuned_trials"] == 2
    assert not out["b@ur5"]["within"]
    assert out["c@ur5"]["within"] and out["c@ur5"]["ratio"] is None
    assert not out["d@ur5"]["within"]


def test_check_rows_give_no_verdict_without_random_trials() -> None:
    """A study with no random trials yet (or left out by --study) has no verdict, not an "ok"."""
    tuned = [{"study": s, "number": 0, "state": "COMPLETE", "feasible": True, "objective": 1.0}
             for s in ("a@ur5", "b@ur5")]
    random = [{"study": "a@ur5/random", "number": 0, "state": "COMPLETE", "feasible": True, "objective": 1.2}]
    assert list(check_rows(tuned, random, 0.05)) == ["a@ur5"]


def test_study_option_checks_only_the_named_studies(tmp_path: Path) -> None:
    """--study NAME random-searches that study only; a name that is no study of the folder is one line, exit 2."""
    text = TINY.replace("trials = 4", "trials = 1") + """
[controllers.computed-torque]
ct_Kp = { low = 400.0, high = 6400.0 }
"""
    out = tmp_path / "out"
    code, output = _run("run", str(write_spec(tmp_path, text)), "--out", str(out), "-q", "--backend", "inline")
    assert code == 0, output
    code, output = _run("check", str(out), "--study", "computed-torque@ur5", "-q", "--backend", "inline")
    assert code in (0, 1), output
    assert {r["study"] for r in pq.read_table(out / "random.parquet").to_pylist()} == {"computed-torque@ur5/random"}
    assert list(json.loads((out / "check.json").read_text())["studies"]) == ["computed-torque@ur5"]
    assert "pd@ur5" not in output
    code, output = _run("check", str(out), "--study", "pd@ur10", "-q", "--backend", "inline")
    assert code == 2 and "--study pd@ur10 is not a study of" in output and "pd@ur5" in output
    assert len(output.strip().splitlines()) == 1


def test_a_random_search_does_not_depend_on_how_the_tuned_study_samples() -> None:
    """The random check's defining part leaves out sampler, startup_trials and polish (a check of the same space,
    cells and budget holds the same random trials) but keeps the seed, the trials' batch and the budget."""
    base = parse_tune_spec(tomllib.loads(TINY), "t.toml")
    same = [tomllib.loads(TINY.replace('sampler = "tpe"', 'sampler = "multivariate-tpe"\npolish = 0.2\n'
                                       'startup_trials = 3'))]
    other = [tomllib.loads(TINY.replace("seed = 7", "seed = 8")), tomllib.loads(TINY.replace("batch = 2", "batch = 3")),
             tomllib.loads(TINY.replace("noise_multiple = 3.0", "noise_multiple = 2.0"))]
    key = random_defining(study_defining(base))
    assert all(random_defining(study_defining(parse_tune_spec(raw, "t.toml"))) == key for raw in same)
    assert all(random_defining(study_defining(parse_tune_spec(raw, "t.toml"))) != key for raw in other)
    assert study_defining(parse_tune_spec(same[0], "t.toml")) != study_defining(base)
