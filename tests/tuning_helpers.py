"""A tiny tuning spec for the tests: pd on ur5, two gains, four trials of 0.3 s runs."""

from __future__ import annotations

from pathlib import Path

TINY = """name = "tiny"
sampler = "tpe"
seed = 7
trials = 4
batch = 2

[controllers.pd]
K = { low = [200.0, 10.0], high = [1600.0, 80.0] }
Lambda = { low = 20.0, high = 160.0, structure = "scalar" }

[[train]]
robot = "ur5"
scenario = ["payload"]
seed = [1]
duration = 0.3

[budget]
noise_multiple = 3.0
robust_delay = 0.002
robust_multiple = 5.0
"""

HOLDOUT = """
[[holdout]]
robot = "ur5"
scenario = "payload"
seed = [5, 6]
duration = 0.3
"""


def write_spec(tmp_path: Path, text: str = TINY, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path
