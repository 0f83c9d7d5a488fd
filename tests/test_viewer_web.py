"""The Rerun web viewer, in headless Chromium, shows a real run.rrd: its robot drawn, no errors.

Drives scripts/viewer_screenshots.py's functions. Needs playwright (the `docs` extra, in `test`)
and /usr/bin/chromium (Debian's package; .ci/run installs it); without them the browser test skips
and says which is missing.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "viewer_screenshots.py"


def load_script() -> ModuleType:
    """scripts/viewer_screenshots.py as a module (scripts/ is not a package)."""
    spec = importlib.util.spec_from_file_location("viewer_screenshots", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


vs = load_script()


def short_run(folder: Path) -> Path:
    """A 0.4 s quick-start run (darc, payload) written by the CLI; its run folder."""
    subprocess.run([sys.executable, "-m", "darc_cli", "simulate", "--controller", "darc", "--scenario", "payload",
                    "--duration", "0.4", "--out", str(folder)], check=True, stdout=subprocess.DEVNULL)
    (run,) = [p for p in folder.iterdir() if (p / "run.rrd").is_file()]
    return run


def message(*fields: tuple[int, bytes]) -> bytes:
    """A protobuf message of length-delimited fields."""
    return b"".join(bytes([number << 3 | 2, len(value)]) + value for number, value in fields)


def test_state_strings_read_nested_messages_and_view_errors() -> None:
    """The viewer-state reader finds strings in nested messages, text before message, and view errors."""
    view = message((1, b"robot"), (4, message((1, b"error"), (2, b"No transform path"))))
    state = message((1, b"rec-1"), (2, view), (3, b"sim_time"))
    strings = vs.protobuf_strings(state)
    assert strings == ["rec-1", "robot", "error", "No transform path", "sim_time"]
    assert vs.view_errors(strings) == ["No transform path"]
    assert vs.view_errors(vs.protobuf_strings(message((1, b"rec-1"), (2, message((1, b"robot")))))) == []


@pytest.mark.process
def test_blueprint_layout_places_views_and_finds_the_tabs(tmp_path: Path) -> None:
    """The blueprint read back from a real run.rrd lays out one 3-D view and a tab container with named tabs."""
    run = short_run(tmp_path)
    root, nodes = vs.read_blueprint(run / "run.rrd")
    rects = vs.layout(root, nodes, (0, 0, *vs.VIEWPORT))
    (spatial,) = vs.view_rects(nodes, rects, "3D")
    x0, y0, x1, y1 = spatial
    assert 0 <= x0 < x1 <= vs.VIEWPORT[0] and 0 < y0 < y1 <= vs.VIEWPORT[1]
    tabs = vs.first_tabs(root, nodes, rects)
    assert tabs is not None and len(tabs.children) >= 2
    assert all(nodes[c].name for c in tabs.children)


def test_tab_centres_and_dark_fraction_on_drawn_pixels() -> None:
    """Tab labels are runs of ink split by wide gaps (not 1-px separators); a uniform view has no dark share."""
    image = np.full((40, 300, 3), 250.0)
    image[:, 0] = 120  # a pane separator, top to bottom
    for a, b in ((10, 14), (18, 60), (90, 140), (170, 171)):  # icon + label, label, speck
        image[8:16, a:b] = 40
    assert vs.tab_centres(image, (0, 0, 300, 24), 5) == [(34.5, 12.0), (114.5, 12.0)]
    assert vs.dark_fraction(image, (1, 24, 300, 40)) == 0.0
    assert vs.dark_fraction(image, (10, 8, 60, 16)) > 0.5


@pytest.mark.process
@pytest.mark.slow
def test_web_viewer_shows_the_robot_of_a_real_recording(tmp_path: Path) -> None:
    """The web viewer loads a real 0.4 s run.rrd with no error of its own and draws the robot in its 3-D view."""
    if reason := vs.chromium_missing():
        pytest.skip(reason)
    run = short_run(tmp_path)
    root, nodes = vs.read_blueprint(run / "run.rrd")
    (spatial,) = vs.view_rects(nodes, vs.layout(root, nodes, (0, 0, *vs.VIEWPORT)), "3D")
    with vs.serve_web(run / "run.rrd") as url, vs.open_viewer(url) as viewer:
        vs.wait_loaded(viewer, run.name)  # raises with the viewer's errors if it never shows the run
        assert viewer.page.evaluate("() => document.querySelector('canvas')?.width ?? 0") > 0
        vs.hide_panels(viewer)
        image = vs.to_array(viewer.settle())
        errors = list(viewer.errors)
    assert errors == []
    assert vs.view_errors(viewer.state) == []
    x0, y0, x1, y1 = (round(v) for v in spatial)
    # measured: the 3-D view's empty background and grid have no pixel below 128 and a std < 1;
    # with the UR5 drawn, 16 % of the view is dark and the std is ≈ 60
    assert vs.dark_fraction(image, spatial) > 0.03
    assert image[y0:y1, x0:x1].mean(axis=2).std() > 25
