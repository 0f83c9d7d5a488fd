"""Writer-process handlers for the Worker tests (imported by the child through PYTHONPATH)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np


class SlowCounter:
    """Takes ``setup["delay"]`` s to build (as the Rerun SDK's import does), then counts the rows it gets."""

    def __init__(self, setup: dict[str, Any]) -> None:
        time.sleep(setup["delay"])
        self.path = Path(setup["path"])
        self.t: list[float] = []

    def block(self, arrays: dict[str, np.ndarray], message: Any) -> None:
        self.t += arrays["t"].tolist()

    def close(self, message: Any) -> None:
        self.path.write_text(" ".join(f"{t:g}" for t in self.t))


class Threads:
    """Starts one idle thread per block (as the Foxglove and Rerun SDKs start their runtimes after setup)."""

    def __init__(self, setup: dict[str, Any]) -> None:
        import threading

        self.stop = threading.Event()
        self.threads: list[Any] = []

    def block(self, arrays: dict[str, np.ndarray], message: Any) -> None:
        import threading

        thread = threading.Thread(target=self.stop.wait, daemon=True)
        thread.start()
        self.threads.append(thread)

    def close(self, message: Any) -> None:
        self.stop.set()
