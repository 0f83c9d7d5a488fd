"""examples/darc-pid installed as a real distribution: found by its entry point in fresh processes, recorded,
reproduced from its config.toml, and run in campaigns next to DARC."""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq
import pytest

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "darc-pid"


def _readme_block(lang: str) -> str:
    """The first ``lang`` code block of the README's "Your own controller" section (what a user copies)."""
    section = (ROOT / "README.md").read_text().split("## Your own controller", 1)[1].split("\n## ", 1)[0]
    return section.split(f"```{lang}\n", 1)[1].split("```", 1)[0]


#: the README's campaign, made short
SPEC = "duration = 0.3\n" + _readme_block("toml")


@dataclass(frozen=True)
class Installed:
    """The example installed with pip into its own folder, and the environment that sees it."""

    source: Path  # the copy pip built
    site: Path
    env: dict[str, str]
    seconds: float  # what pip install took


def _can_build_without_isolation() -> bool:
    """setuptools builds a wheel by itself from 70.1 on; before, only with the ``wheel`` package next to it."""
    major, minor = (int(x) for x in importlib.metadata.version("setuptools").split(".")[:2])
    return (major, minor) >= (70, 1) or importlib.util.find_spec("wheel") is not None


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    """``pip install --target`` of a copy of the example (no build isolation where this environment can build)."""
    root = tmp_path_factory.mktemp("darc-pid")
    source = root / "darc-pid"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    site = root / "site"
    # without the wheel package an old setuptools cannot build: pip then fetches the build tools itself
    isolation = [] if not _can_build_without_isolation() else ["--no-build-isolation"]
    start = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", *isolation, "--target",
                               str(site), str(source)], capture_output=True, text=True, timeout=180, check=False)
    except subprocess.TimeoutExpired:
        pytest.skip("pip install of the example took over 180 s (no index to fetch the build tools from?)")
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        pytest.skip(f"pip could not build the example here: {done.stderr.strip().splitlines()[-1:]}")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)}
    return Installed(source, site, env, seconds)


def _darc(inst: Installed, *args: object, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([sys.executable, "-m", "darc_cli", *map(str, args)], capture_output=True, text=True,
                          env=inst.env, timeout=timeout, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def _one_run(out: Path) -> Path:
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    return folder


@pytest.fixture(scope="module")
def recorded(installed: Installed, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One ``darc simulate --controller pid`` run folder, recorded to MCAP."""
    out = tmp_path_factory.mktemp("runs")
    _darc(installed, "simulate", "--controller", "pid", "--scenario", "payload", "--duration", 0.3, "--out", out,
          "--no-rrd", "-q")
    return _one_run(out)


def _rms(folder: Path) -> dict[str, float]:
    return {r["axis:controller.kind"]: r["position_rms_mm"] for r in pq.read_table(folder / "runs.parquet").to_pylist()
            if r["status"] == "complete"}


def test_pip_installs_a_distribution_with_the_entry_point(installed: Installed) -> None:
    """The installed darc-pid 0.1.0 declares `pid` in the darc.controllers group; darc lists it in a new process."""
    (dist,) = importlib.metadata.distributions(path=[str(installed.site)])
    assert (dist.metadata["Name"], dist.version) == ("darc-pid", "0.1.0")
    assert [(ep.group, ep.name, ep.value) for ep in dist.entry_points] == [
        ("darc.controllers", "pid", "darc_pid:TaskSpacePID")]
    code = "from darc_cli.control import available; print([(i.name, i.origin) for i in available()][-1])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=installed.env, check=True)
    assert done.stdout.strip() == "('pid', 'entry point (darc-pid)')"
    print(f"pip install: {installed.seconds:.1f} s")


def test_simulate_records_the_plugin_it_ran(installed: Installed, recorded: Path) -> None:
    """summary.json names controller pid and its plugin (dist, version, source hash); config.toml keeps it."""
    summary = json.loads((recorded / "summary.json").read_text())
    assert summary["status"] == "complete"
    assert (recorded / "run.mcap").stat().st_size > 0
    assert summary["controller"] == "pid"
    source = (installed.site / "darc_pid" / "__init__.py").read_bytes()
    assert summary["controller_plugin"] == {"name": "pid", "origin": "entry point (darc-pid)", "version": "0.1.0",
                                            "source_sha256": hashlib.sha256(source).hexdigest()[:16]}
    config = (recorded / "config.toml").read_text()
    assert "[controller.plugin]" in config and "[controller.params]" in config


def test_config_toml_reproduces_the_run(installed: Installed, recorded: Path, tmp_path: Path) -> None:
    """`darc simulate --config <run>/config.toml` gives the same metrics, bit for bit."""
    _darc(installed, "simulate", "--config", recorded / "config.toml", "--out", tmp_path, "--no-mcap", "--no-rrd",
          "-q")
    again = json.loads((_one_run(tmp_path) / "summary.json").read_text())
    assert again["metrics"] == json.loads((recorded / "summary.json").read_text())["metrics"]
    assert again["controller_plugin"]["source_sha256"] == json.loads(
        (recorded / "summary.json").read_text())["controller_plugin"]["source_sha256"]


@pytest.fixture(scope="module")
def one_worker(installed: Installed, tmp_path_factory: pytest.TempPathFactory) -> dict[str, float]:
    """pid against darc, 2 runs of 0.3 s, one after the other in the campaign's process: RMS per controller."""
    root = tmp_path_factory.mktemp("campaign")
    (root / "spec.toml").write_text(SPEC)
    _darc(installed, "campaign", "run", root / "spec.toml", "--backend", "inline", "--out",
          root / "out", "--record", "none", "-q")
    return _rms(root / "out")


def test_campaign_with_two_workers_gives_the_same_rows(installed: Installed, one_worker: dict[str, float],
                                                       tmp_path: Path) -> None:
    """A 2-worker campaign of pid vs darc completes both runs with the same position RMS as 1 worker."""
    (tmp_path / "spec.toml").write_text(SPEC)
    _darc(installed, "campaign", "run", tmp_path / "spec.toml", "--workers", 2, "--out", tmp_path / "out",
          "--record", "none", "-q")
    assert set(one_worker) == {"darc", "pid"}
    assert _rms(tmp_path / "out") == one_worker


def test_campaign_on_ray_gives_the_same_rows(installed: Installed, one_worker: dict[str, float],
                                             tmp_path: Path) -> None:
    """`--backend ray` (a local Ray started by the campaign) finds the plugin in its actors: the same RMS."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("ray is not installed (pip install -e '.[ray]')")
    (tmp_path / "spec.toml").write_text(SPEC)
    _darc(installed, "campaign", "run", tmp_path / "spec.toml", "--workers", 2, "--backend", "ray", "--out",
          tmp_path / "out", "--record", "none", "-q", timeout=180)
    assert _rms(tmp_path / "out") == one_worker


def test_the_readmes_law_file_runs(tmp_path: Path) -> None:
    """The README's law.py runs with `--controller law.py:MyLaw`: a complete run folder named and recorded by it."""
    (tmp_path / "law.py").write_text(_readme_block("python"))
    done = subprocess.run([sys.executable, "-m", "darc_cli", "simulate", "--controller", "law.py:MyLaw", "-s",
                           "payload", "--duration", "0.3", "--out", "runs", "--no-mcap", "--no-rrd", "-q"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    folder = _one_run(tmp_path / "runs")
    assert "-ur5-MyLaw-circle-payload" in folder.name
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["status"], summary["controller"], summary["controller_plugin"]["origin"]) == (
        "complete", "MyLaw", "file")
    assert summary["metrics"]["position_rms_mm"] < 10.0


def test_the_examples_own_tests_pass(installed: Installed) -> None:
    """examples/darc-pid/tests pass against the installed distribution."""
    tests = installed.source / "tests"
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tests)],
                          capture_output=True, text=True, env=installed.env, cwd=installed.source, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stdout[-3000:]
