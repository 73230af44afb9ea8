"""The launcher's stderr: its notes and errors, every node's output lines, the progress bar (stdout
carries only the report)."""

from __future__ import annotations

import sys
import threading
from typing import Any

PROG = "anymal-lqr-launch"


class Console:
    """Serialises stderr lines of the launcher and its node-output threads around the progress bar."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self._lock = threading.Lock()
        self._bar: Any = None

    def line(self, text: str) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.write(text, file=sys.stderr)
            else:
                sys.stderr.write(text + "\n")
                sys.stderr.flush()

    def note(self, text: str) -> None:
        if not self.quiet:
            self.line(f"{PROG}: {text}")

    def error(self, text: str) -> None:
        self.line(f"{PROG}: {text}")

    def open_bar(self, total_s: float, desc: str) -> None:
        if self.quiet or not sys.stderr.isatty():
            return  # a redrawn bar in a log file or pipe is noise
        from tqdm import tqdm

        with self._lock:
            self._bar = tqdm(
                total=total_s,
                desc=desc,
                unit="s",
                file=sys.stderr,
                leave=False,
                dynamic_ncols=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s sim "
                "[{elapsed}<{remaining}]",
            )

    def progress(self, sim_time_s: float) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.n = min(sim_time_s, self._bar.total)
                self._bar.refresh()

    def close_bar(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.close()
                self._bar = None
