"""Campaign report: tables and embedded figures in HTML, ratios equal to those computed from runs.parquet."""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from darc_cli import campaign
from tests.campaign_helpers import SMALL


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The small campaign through the Python API (representatives recorded), then its report with LaTeX."""
    folder = tmp_path_factory.mktemp("campaign")
    table = campaign.run(campaign.load(SMALL), workers=1, out=folder)
    assert table.num_rows == 12 and table.schema.metadata[b"folder"].decode() == str(folder)
    data = campaign.report(folder, latex=folder / "tex")
    return folder, data


def test_representatives_are_recorded_run_folders(report: tuple[Path, dict[str, Any]]) -> None:
    """Per cell, the median sample is recorded under every controller as a run folder with run.mcap."""
    folder, _ = report
    reps = json.loads((folder / "representatives.json").read_text())
    assert len(reps) == 2 and all(set(by) == {"pd", "darc"} for by in reps.values())
    for by in reps.values():
        for key in by.values():
            assert (folder / "runs" / key / "run.mcap").stat().st_size > 0
            assert json.loads((folder / "runs" / key / "summary.json").read_text())["status"] == "complete"


def test_html_is_self_contained_with_tables_and_decodable_images(report: tuple[Path, dict[str, Any]]) -> None:
    """report.html holds the headline, controller and ratio tables and base64 PNGs that decode as images."""
    folder, data = report
    text = (folder / "report.html").read_text()
    assert text.count('<table class="controllers">') == 2 and text.count('<table class="ratios">') == 2
    assert '<table class="headline">' in text
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == sum(len(f) for f in data["figures"].values()) == 10  # 5 figures per cell
    for b64 in images:
        with Image.open(io.BytesIO(base64.b64decode(b64))) as img:
            img.verify()
            assert img.format == "PNG" and img.size[0] > 200
    assert "src=\"http" not in text and "<script" not in text
    assert "darc campaign report" in text and "pinocchio" in text  # environment and reproduction


def _ratios_from_parquet(folder: Path) -> dict[str, np.ndarray]:
    rows = pq.read_table(folder / "runs.parquet").to_pylist()
    out: dict[str, np.ndarray] = {}
    for cell in {r["cell"] for r in rows}:
        darc = {r["pair"]: r["position_rms_mm"] for r in rows if r["cell"] == cell and r["controller"] == "darc"}
        pd = {r["pair"]: r["position_rms_mm"] for r in rows if r["cell"] == cell and r["controller"] == "pd"}
        out[cell] = np.array([darc[p] / pd[p] for p in sorted(darc)])
    return out


def test_reported_ratios_equal_those_from_the_table(report: tuple[Path, dict[str, Any]]) -> None:
    """Geometric mean, win share and the interval around it match runs.parquet's paired rows; HTML prints them."""
    folder, data = report
    text = (folder / "report.html").read_text()
    for cell, ratios in _ratios_from_parquet(folder).items():
        r = data["cells"][cell]["ratios"]["pd"]
        assert r["n"] == ratios.size == 3
        assert r["geomean"] == pytest.approx(float(np.exp(np.log(ratios).mean())), rel=1e-12)
        assert r["wins"] == pytest.approx(float(np.mean(ratios < 1)))
        tol = 1e-12 * ratios.max()  # exp(mean(log r)) of equal resamples is r up to rounding
        assert ratios.min() - tol <= r["low"] <= r["geomean"] <= r["high"] <= ratios.max() + tol
        assert f"<td>{r['geomean']:.3f}</td>" in text


def test_report_is_deterministic_and_writes_markdown_and_latex(report: tuple[Path, dict[str, Any]]) -> None:
    """A second report gives the same statistics; Markdown links its figures; LaTeX tables use booktabs."""
    folder, data = report
    again = campaign.report(folder, markdown=folder / "again.md", html=folder / "again.html")
    assert json.dumps(again["cells"], sort_keys=True) == json.dumps(data["cells"], sort_keys=True)
    md = (folder / "report.md").read_text()
    for link in re.findall(r"\]\((figures/[^)]+\.png)\)", md):
        assert (folder / link).exists()
    assert "| darc / pd | 3 |" in md
    tex = (folder / "tex" / "headline.tex").read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    assert len(list((folder / "tex").glob("*.tex"))) == 3
