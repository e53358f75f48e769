"""Progress of a long job on stderr: a live one-line bar on a terminal, plain lines elsewhere.

``mode``: ``bar`` (rewrite one line in place), ``lines`` (a full line at most every
``line_every`` seconds, for logs and CI), ``off``, or ``auto`` (bar when the stream is a terminal).

Progress is not worth a run: a stream whose reader has gone (``spreadlab train ... 2>&1 | head``)
or that was closed takes no more output (``write``), and the run goes on; its files are the
record.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from typing import Any, TextIO

BAR_WIDTH = 24


def write(stream: TextIO, text: str) -> bool:
    """Write and flush ``text``; False, and nothing raised, where the stream cannot take it (a
    pipe whose reader has gone, a closed file). A broken pipe's descriptor then points at
    /dev/null, so that neither later writes nor Python's flush at exit fail on it."""
    try:
        stream.write(text)
        stream.flush()
    except BrokenPipeError:
        with contextlib.suppress(OSError, ValueError):
            quiet = os.open(os.devnull, os.O_WRONLY)
            os.dup2(quiet, stream.fileno())
            os.close(quiet)
        return False
    except (OSError, ValueError):  # closed, or an error of the device: give up on it
        return False
    return True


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
            self.open_bar = write(self.stream, "\r" + text + "\x1b[K")
            return
        now = time.perf_counter()
        if now - self.last_line >= self.line_every or steps >= self.total:
            self.last_line = now
            write(self.stream, text + "\n")

    def message(self, text: str) -> None:
        """A line of its own (after the bar, if one is showing); none with mode ``off``."""
        if self.mode != "off":
            self.notice(text)

    def notice(self, text: str) -> None:
        """A line of its own whatever the mode: what a user must hear of even with progress
        off (a checkpoint skipped, rows that could not be kept, why a run stopped)."""
        self.close()
        who = f"{self.label}: " if self.label else ""
        write(self.stream, f"spreadlab: {who}{text}\n")

    def close(self) -> None:
        if self.open_bar:
            write(self.stream, "\n")
            self.open_bar = False
