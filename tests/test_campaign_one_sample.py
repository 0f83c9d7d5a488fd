"""Campaign and tuning reports of cells with one sample: their numbers, no distribution, no spread."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from darc_cli import campaign
from darc_cli.campaigns.report import excitation_labels, excited_parameters, interval, plot_kind, spread, theta_panels
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.tuning.report import ratio_ci

SPEC = """name = "one"
duration = 0.3
robot = "ur5"
scenario = "payload"

[grid]
"controller.kind" = ["pd", "darc"]

[monte_carlo]
samples = 1
seed = 7
"""


@pytest.fixture(scope="module")
def one_sample(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A campaign of one cell, pd and darc, one 0.3 s sample each, and its report."""
    folder = tmp_path_factory.mktemp("campaign")
    spec = folder.parent / f"{folder.name}.toml"
    spec.write_text(SPEC)
    campaign.run(campaign.load(spec), workers=1, out=folder / "out")
    return folder / "out", campaign.report(folder / "out")


def test_one_sample_cells_print_no_spread(one_sample: tuple[Path, dict[str, Any]]) -> None:
    """report.md and report.html give each controller's RMS with "± –" and the one pair's ratio without an
    interval; no spread reads 0.000."""
    folder, _ = one_sample
    for name in ("report.md", "report.html"):
        text = (folder / name).read_text()
        assert "± 0.000" not in text and "[0.000" not in text
        assert text.count("± –") == 2, name  # pd and darc
        assert "1 pair: no interval" in text
    md = (folder / "report.md").read_text()
    (ratio_row,) = [line for line in md.splitlines() if line.startswith("| darc / pd |")]
    assert ratio_row.split(" | ")[3] == "–"  # the 95 % CI column


def test_one_sample_figures_are_made_as_markers(one_sample: tuple[Path, dict[str, Any]]) -> None:
    """The figures are written as PNGs and linked from report.md; with n = 1 every series is a marker, not a box."""
    folder, data = one_sample
    (cell,) = data["figures"]
    assert {"distribution", "ratios", "theta", "rms-vs-torque"} <= set(data["figures"][cell])
    md = (folder / "report.md").read_text()
    links = re.findall(r"\]\((figures/[^)]+\.png)\)", md)
    assert len(links) == len(data["figures"][cell])
    for link in links:
        with Image.open(folder / link) as img:
            assert img.format == "PNG"
    counts = [s["runs"] - s["failures"] for s in data["cells"][cell]["controllers"].values()]
    assert [plot_kind(n) for n in counts] == ["marker", "marker"]


def test_plot_kind_spread_and_interval_are_decided_by_the_sample_count() -> None:
    """A box from two samples on, a marker for one, nothing for none; a spread or interval of one sample is "–"."""
    assert [plot_kind(n) for n in (0, 1, 2, 30)] == ["none", "marker", "box", "box"]
    assert spread(0.0, 1) == "–" and spread(0.0, 2) == "0.000" and spread(float("nan"), 5) == "–"
    assert interval(0.9, 0.9, 1) == "–" and interval(0.8, 0.9, 2) == "[0.800, 0.900]"
    assert interval(float("nan"), 0.9, 3) == "–"


def test_tuning_report_ratios_of_one_pair_have_no_interval() -> None:
    """The tuning report's held-out ratio of one pair reads "0.950 – (n=1)", of three its interval."""
    assert ratio_ci({"n": 1, "geomean": 0.95, "low": float("nan"), "high": float("nan")}) == "0.950 – (n=1)"
    assert ratio_ci({"n": 3, "geomean": 0.95, "low": 0.9, "high": 1.0}) == "0.950 [0.900, 1.000] (n=3)"
    assert ratio_ci({"n": 0}) == "–"


def test_the_theta_figure_shows_excited_parameters_first(one_sample: tuple[Path, dict[str, Any]]) -> None:
    """The representative darc run's path excites the payload mass, not every friction term; the θ̂ panels list the
    excited parameters first, each group by score."""
    folder, _ = one_sample
    (by,) = json.loads((folder / "representatives.json").read_text()).values()
    run = read_mcap(folder / "runs" / by["darc"] / "run.mcap")
    excited = excited_parameters(folder / "runs" / by["darc"], run.parameter_names, run.theta_max - run.theta_min)
    assert excited is not None and excited.shape == (len(run.parameter_names),)
    assert excited[run.parameter_names.index("payload.m")] and not excited.all()
    labels = excitation_labels(folder / "runs" / by["darc"], run.parameter_names, run.theta_max - run.theta_min)
    assert labels is not None and set(labels) <= {"excited", "barely excited", "not excited"}
    assert [g == "excited" for g in labels] == excited.tolist()
    np.testing.assert_array_equal(theta_panels(np.array([3.0, 2.0, 9.0, 1.0]), np.array([True, True, False, True])),
                                  [0, 1, 3, 2])
