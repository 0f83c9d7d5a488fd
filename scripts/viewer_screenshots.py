"""Screenshots of the Rerun web viewer showing the quick-start run, made in headless Chromium.

    python scripts/viewer_screenshots.py            # → docs/images/viewer.png, viewer-<tab>.png

It runs `darc simulate --controller darc --scenario payload` (4 s by default: most of a turn of its
circle) into a temporary folder, serves its run.rrd with `rerun --serve-web` on free localhost
ports, opens the web viewer in headless Chromium (Playwright, the system's /usr/bin/chromium, SwiftShader for WebGL) and
waits for the viewer's own state (`WebHandle.viewer_state()`) to hold the recording, its timeline
and every view without an error, then for the picture to stop changing. The side panels are
hidden so the blueprint's views fill the picture. `viewer.png` is the blueprint as it opens; then
each other tab of its first tab container is clicked and saved as `viewer-<tab name>.png`. Tabs
are found from the blueprint stored in run.rrd (names, count, position in the layout) and from
the tab strip's pixels, so a renamed or added tab needs no change here.

tests/test_viewer_web.py drives the same functions on a short recording. Needs the `docs` extra
(playwright) and Chromium (`apt-get install chromium`; CI's .ci/run installs it).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

CHROMIUM = Path("/usr/bin/chromium")
# Headless Chromium as root on a machine without a GPU or a network: no sandbox, software WebGL
# (SwiftShader through ANGLE), and none of the background fetches the closed network refuses.
CHROMIUM_FLAGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
VIEWPORT = (1280, 800)
TAB_STRIP = 24  # px: egui_tiles' tab bar height at the viewer's default zoom
PANELS = ("top", "blueprint", "selection", "time")
STATE_JS = "() => window._handle ? Array.from(window._handle.viewer_state()) : null"
# Console errors that are the closed network, not the viewer: its update check, examples and telemetry.
NETWORK_NOISE = re.compile(r"ERR_NAME_NOT_RESOLVED|ERR_INTERNET_DISCONNECTED|^TypeError: Failed to fetch")
KIND = {1: "tabs", 2: "horizontal", 3: "vertical", 4: "grid"}


# --- the blueprint stored in run.rrd ---------------------------------------------------------
@dataclass
class Node:
    """A container or view of the stored blueprint."""

    path: str  # "container/<uuid>" or "view/<uuid>"
    kind: str  # tabs | horizontal | vertical | grid | view
    name: str = ""
    children: list[str] = field(default_factory=list)
    shares: list[float] = field(default_factory=list)
    view_class: str = ""


def read_blueprint(rrd: Path) -> tuple[str, dict[str, Node]]:
    """The root container's path and every container and view of the blueprint in ``rrd``."""
    import rerun.chunk as rc

    reader = rc.RrdReader(str(rrd))
    nodes: dict[str, Node] = {}
    root = ""
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        row = {f.name: batch.column(f.name).to_pylist()[-1] for f in batch.schema if ":" in f.name}
        one = {k: v[0] if isinstance(v, list) and v else None for k, v in row.items()}  # mono components
        path = chunk.entity_path.lstrip("/")
        if path == "viewport":
            root = f"container/{uuid.UUID(bytes=bytes(one['ViewportBlueprint:root_container']))}"
        elif path.startswith("container/"):
            kind = KIND.get(one["ContainerBlueprint:container_kind"], "grid")
            shares = row.get(f"ContainerBlueprint:{'col' if kind == 'horizontal' else 'row'}_shares")
            nodes[path] = Node(path, kind, one.get("ContainerBlueprint:display_name") or "",
                               row.get("ContainerBlueprint:contents") or [], shares or [])
        elif path.startswith("view/") and path.count("/") == 1:
            nodes[path] = Node(path, "view", one.get("ViewBlueprint:display_name") or "",
                               view_class=one.get("ViewBlueprint:class_identifier") or "")
    return root, nodes


Rect = tuple[float, float, float, float]  # x0, y0, x1, y1 in CSS pixels


def layout(root: str, nodes: dict[str, Node], rect: Rect) -> dict[str, Rect]:
    """Where each visible node sits when ``root`` fills ``rect`` (tabs: their first tab, below the strip)."""
    out: dict[str, Rect] = {root: rect}
    node = nodes.get(root)
    if node is None or not node.children or node.kind == "grid":
        return out
    x0, y0, x1, y1 = rect
    if node.kind == "tabs":
        out |= layout(node.children[0], nodes, (x0, y0 + TAB_STRIP, x1, y1))
        return out
    shares = node.shares if len(node.shares) == len(node.children) else [1.0] * len(node.children)
    edges = np.concatenate([[0.0], np.cumsum(shares)]) / sum(shares)
    for child, a, b in zip(node.children, edges[:-1], edges[1:], strict=True):
        if node.kind == "horizontal":
            out |= layout(child, nodes, (x0 + a * (x1 - x0), y0, x0 + b * (x1 - x0), y1))
        else:
            out |= layout(child, nodes, (x0, y0 + a * (y1 - y0), x1, y0 + b * (y1 - y0)))
    return out


def first_tabs(root: str, nodes: dict[str, Node], rects: dict[str, Rect]) -> Node | None:
    """The first tab container on screen (root first, then left to right, top to bottom)."""
    on_screen = [nodes[p] for p in sorted(rects, key=lambda p: (rects[p][1], rects[p][0])) if p in nodes]
    return next((n for n in on_screen if n.kind == "tabs"), None)


def view_rects(nodes: dict[str, Node], rects: dict[str, Rect], view_class: str) -> list[Rect]:
    """The content rectangles (below each view's own title strip) of the views of ``view_class``."""
    return [(x0, y0 + TAB_STRIP, x1, y1) for p, (x0, y0, x1, y1) in rects.items()
            if p in nodes and nodes[p].view_class == view_class]


# --- pixels --------------------------------------------------------------------------------------
def to_array(png: bytes) -> np.ndarray:
    """An RGB screenshot as a (height, width, 3) float array."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)


def tab_centres(image: np.ndarray, strip: Rect, count: int) -> list[tuple[float, float]]:
    """The centres of the first ``count`` tab labels in a tab strip: runs of ink split by wide gaps."""
    x0, y0, x1, y1 = (round(v) for v in strip)
    band = image[y0 + 3:y1 - 3, x0:x1]
    background = np.median(band.reshape(-1, 3), axis=0)
    rows = (np.abs(band - background).sum(axis=2) > 60).sum(axis=0)
    ink = (rows > 0) & (rows < band.shape[0])  # a column inked top to bottom is a separator between panes
    groups: list[list[int]] = []
    for x in np.flatnonzero(ink):
        if groups and x - groups[-1][1] <= 10:  # icon-to-label and inter-word gaps are narrower
            groups[-1][1] = x
        else:
            groups.append([x, x])
    labels = [(a, b) for a, b in groups if b - a >= 4]  # not specks
    return [(x0 + (a + b) / 2, (y0 + y1) / 2) for a, b in labels[:count]]


def dark_fraction(image: np.ndarray, rect: Rect) -> float:
    """The share of pixels in ``rect`` darker than mid-grey: meshes on the viewer's light background."""
    x0, y0, x1, y1 = (round(v) for v in rect)
    region = image[y0:y1, x0:x1].mean(axis=2)
    return float((region < 128).mean()) if region.size else 0.0


# --- the viewer's own state ----------------------------------------------------------------------
def protobuf_strings(data: bytes) -> list[str]:
    """Every string of an encoded protobuf message, depth first, read without its schema."""
    out: list[str] = []

    def walk(buf: bytes) -> bool:
        i = 0
        while i < len(buf):
            key, i = varint(buf, i)
            wire = key & 7
            if key >> 3 == 0 or wire in (3, 4, 6, 7):
                return False
            if wire == 0:
                _, i = varint(buf, i)
            elif wire in (1, 5):
                i += 8 if wire == 1 else 4
            else:
                size, i = varint(buf, i)
                part = buf[i:i + size]
                if len(part) < size:
                    return False
                i += size
                if (text := printable(part)) is not None:  # text first: "error" also parses as a message
                    out.append(text)
                    continue
                mark = len(out)
                if not walk(part):
                    del out[mark:]
        return i == len(buf)

    walk(data)
    return out


def printable(part: bytes) -> str | None:
    """``part`` as text when it is non-empty UTF-8 without control characters, else None."""
    try:
        text = part.decode()
    except UnicodeDecodeError:
        return None
    return text if text and text.isprintable() else None


def varint(buf: bytes, i: int) -> tuple[int, int]:
    """A protobuf varint at ``buf[i]`` and the index after it (past the end on truncation)."""
    value = shift = 0
    while i < len(buf):
        byte = buf[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, i
    return value, len(buf) + 1


def view_errors(strings: list[str]) -> list[str]:
    """The errors the viewer reports for its views ("error" followed by its message in the state)."""
    return [strings[i + 1] for i, s in enumerate(strings[:-1]) if s == "error"]


# --- serving and browsing ------------------------------------------------------------------------
def free_port() -> int:
    """A localhost TCP port nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rerun_binary() -> str:
    """The rerun CLI shipped in rerun-sdk's wheel (the binary itself, not the Python shim)."""
    with contextlib.suppress(ImportError):
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / "rerun"
        if binary.is_file():
            return str(binary)
    return shutil.which("rerun") or "rerun"


@contextlib.contextmanager
def serve_web(rrd: Path) -> Iterator[str]:
    """Serve ``rrd`` with the Rerun web viewer on free ports; yields the viewer's URL."""
    web, grpc = free_port(), free_port()
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen([rerun_binary(), "--serve-web", str(rrd), "--web-viewer-port", str(web),
                             "--port", str(grpc)], stdout=log, stderr=log, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not port_open(web):
            if proc.poll() is not None or time.monotonic() > deadline:
                log.seek(0)
                raise RuntimeError(f"rerun --serve-web did not start: {log.read().decode(errors='replace')[-800:]}")
            time.sleep(0.2)
        yield f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc}%2Fproxy"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
        log.close()


def port_open(port: int) -> bool:
    """Whether something accepts connections on localhost:``port``."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def chromium_missing() -> str | None:
    """Why the browser part cannot run here, or None when Playwright and Chromium are installed."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[docs]')"
    if not CHROMIUM.is_file():
        return f"{CHROMIUM} is missing (apt-get install -y --no-install-recommends chromium)"
    return None


@dataclass
class Viewer:
    """A page of the web viewer in headless Chromium, and what it said."""

    page: Any
    errors: list[str] = field(default_factory=list)  # the viewer's own: its ERROR logs, exceptions, local fetches
    state: list[str] = field(default_factory=list)  # strings of its last viewer_state()

    def screenshot(self) -> bytes:
        """The whole page as PNG bytes."""
        return self.page.screenshot()

    def settle(self, timeout: float = 30.0, interval: float = 1.0) -> bytes:
        """The screenshot once two in a row are the same (meshes and plots drawn)."""
        last, deadline = self.screenshot(), time.monotonic() + timeout
        while time.monotonic() < deadline:
            time.sleep(interval)
            shot = self.screenshot()
            if shot == last:
                return shot
            last = shot
        return last


@contextlib.contextmanager
def open_viewer(url: str) -> Iterator[Viewer]:
    """The web viewer at ``url`` in headless Chromium at VIEWPORT, its console watched."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": VIEWPORT[0], "height": VIEWPORT[1]})
            viewer = Viewer(page)
            page.on("console", lambda m: m.type == "error" and is_viewer_error(m.text) and viewer.errors.append(m.text))
            page.on("pageerror", lambda e: viewer.errors.append(f"page error: {e}"))
            page.on("requestfailed", lambda r: local(r.url) and viewer.errors.append(f"{r.url}: {r.failure}"))
            page.goto(url)
            yield viewer
        finally:
            browser.close()


def is_viewer_error(text: str) -> bool:
    """Whether a console error is the viewer's own rather than the closed network's."""
    return not NETWORK_NOISE.search(text.strip())


def local(url: str) -> bool:
    """Whether ``url`` is served by this machine (the viewer's own server)."""
    return url.startswith(("http://127.0.0.1", "http://localhost"))


def wait_loaded(viewer: Viewer, recording_id: str, timeout: float = 240.0) -> None:
    """Wait until the viewer's state holds ``recording_id``, a data timeline and stops changing.

    Views report transient errors while the transforms stream in; they count only if they last.
    """
    deadline, last, same = time.monotonic() + timeout, None, 0
    while time.monotonic() < deadline:
        raw = viewer.page.evaluate(STATE_JS)
        strings = protobuf_strings(bytes(raw)) if raw else []
        loaded = any(recording_id in s for s in strings) and any(s == "sim_time" for s in strings)
        same = same + 1 if loaded and strings == last and not view_errors(strings) else 0
        last, viewer.state = strings, strings
        if same >= 2:
            return
        if viewer.errors:
            break
        time.sleep(1.0)
    raise TimeoutError(f"the viewer did not show recording {recording_id} within {timeout:.0f} s; "
                       f"its errors: {viewer.errors or view_errors(viewer.state) or 'none'}")


def hide_panels(viewer: Viewer) -> None:
    """Hide the viewer's menu, blueprint, selection and time panels: the views fill the page."""
    for panel in PANELS:
        viewer.page.evaluate(f"() => window._handle.override_panel_state('{panel}', 'hidden')")


# --- the screenshots -----------------------------------------------------------------------------
def simulate(folder: Path, duration: float) -> Path:
    """Run the quick-start run for ``duration`` s into ``folder``; its run folder."""
    cmd = [sys.executable, "-m", "darc_cli", "simulate", "--controller", "darc", "--scenario", "payload",
           "--duration", str(duration), "--out", str(folder)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    (run,) = [p for p in folder.iterdir() if (p / "run.rrd").is_file()]
    return run


def slug(name: str) -> str:
    """A file-name part for a tab name."""
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "tab"


def take_screenshots(rrd: Path, recording_id: str, out: Path) -> list[Path]:
    """viewer.png and viewer-<tab>.png of ``rrd`` in ``out``; the files written."""
    from PIL import Image

    root, nodes = read_blueprint(rrd)
    rects = layout(root, nodes, (0, 0, *VIEWPORT))
    tabs = first_tabs(root, nodes, rects)
    shots: list[tuple[str, bytes]] = []
    with serve_web(rrd) as url, open_viewer(url) as viewer:
        wait_loaded(viewer, recording_id)
        hide_panels(viewer)
        shots.append(("viewer", viewer.settle()))
        if tabs is not None:
            x0, y0, x1, _ = rects[tabs.path]
            centres = tab_centres(to_array(shots[0][1]), (x0, y0, x1, y0 + TAB_STRIP), len(tabs.children))
            if len(centres) != len(tabs.children):
                raise RuntimeError(f"found {len(centres)} tab labels for the {len(tabs.children)} tabs")
            for child, (x, y) in list(zip(tabs.children, centres, strict=True))[1:]:
                viewer.page.mouse.click(x, y)
                shots.append((f"viewer-{slug(nodes[child].name if child in nodes else child)}", viewer.settle()))
        if viewer.errors:
            raise RuntimeError(f"the viewer reported errors: {viewer.errors}")
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob("viewer-*.png"):  # tabs renamed or gone since the last run
        stale.unlink()
    written = []
    for name, png in shots:
        path = out / f"{name}.png"
        # a 256-colour palette keeps the UI's flat colours and shrinks the file ~3×
        Image.open(io.BytesIO(png)).convert("RGB").quantize(256).save(path, optimize=True)
        written.append(path)
    return written


def main() -> None:
    """Command line: the run's duration and the output folder."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # 4 s: three quarters of the quick-start circle's first turn, so the actual path shows beside the desired one
    parser.add_argument("--duration", type=float, default=4.0, help="seconds simulated (default 4)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images")
    args = parser.parse_args()
    if reason := chromium_missing():
        sys.exit(f"viewer_screenshots: {reason}")
    with tempfile.TemporaryDirectory() as tmp:
        run = simulate(Path(tmp), args.duration)
        for path in take_screenshots(run / "run.rrd", run.name, args.out):
            print(f"{path} ({path.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
