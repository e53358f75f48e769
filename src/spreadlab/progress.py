"""Progress of a long job on stderr: a live one-line bar on a terminal, plain lines elsewhere.

``mode``: ``bar`` (rewrite one line in place), ``lines`` (a full line at most every
``line_every`` seconds, for logs and CI), ``off``, or ``auto`` (bar when the stream is a terminal).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any, TextIO

BAR_WIDTH = 24


def format_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    whole = round(seconds)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


class Progress:
    """Steps done of ``total``, steps/s, ETA and the latest success and return."""

    def __init__(
        self,
        mode: str,
        total: int,
        stream: TextIO | None = None,
        line_every: float = 10.0,
        label: str | None = None,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        if mode == "auto":
            mode = "bar" if getattr(self.stream, "isatty", lambda: False)() else "lines"
        self.mode = mode
        self.total = max(total, 1)
        self.line_every = line_every
        self.start = time.perf_counter()
        self.first_steps: int | None = None
        self.last_line = -math.inf
        self.open_bar = False
        self.label = label
        """Put before every line of its own (which run it is, where several share a stream)."""

    def text(self, steps: int, row: dict[str, Any], evaluation: dict[str, float]) -> str:
        now = time.perf_counter()
        if self.first_steps is None:
            self.first_steps = steps
            self.start = now
        rate = (steps - self.first_steps) / max(now - self.start, 1e-9)
        eta = (self.total - steps) / rate if rate > 0 else math.inf
        done = min(steps / self.total, 1.0)
        parts = [f"{steps:,}/{self.total:,} steps", f"{rate:,.0f} steps/s"]
        if "success" in evaluation:
            parts.append(f"success {evaluation['success']:.3f}")
        if "train/agent_return" in row:
            parts.append(f"return {row['train/agent_return']:.2f}")
        parts.append(f"ETA {format_duration(eta)}")
        text = " | ".join(parts)
        if self.mode == "bar":
            filled = int(done * BAR_WIDTH)
            text = f"[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {done:4.0%} {text}"
        return text

    def update(self, steps: int, row: dict[str, Any], evaluation: dict[str, float]) -> None:
        if self.mode == "off":
            return
        text = self.text(steps, row, evaluation)
        if self.mode == "bar":
            self.stream.write("\r" + text + "\x1b[K")
            self.stream.flush()
            self.open_bar = True
            return
        now = time.perf_counter()
        if now - self.last_line >= self.line_every or steps >= self.total:
            self.last_line = now
            self.stream.write(text + "\n")
            self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (after the bar, if one is showing); none with mode ``off``."""
        if self.mode != "off":
            self.notice(text)

    def notice(self, text: str) -> None:
        """A line of its own whatever the mode: what a user must hear of even with progress
        off (a checkpoint skipped, rows that could not be kept, why a run stopped)."""
        self.close()
        who = f"{self.label}: " if self.label else ""
        self.stream.write(f"spreadlab: {who}{text}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.open_bar:
            self.stream.write("\n")
            self.stream.flush()
            self.open_bar = False
