# Progress of long work: a rich bar on a terminal, and in logs (output not a terminal) one plain line
# every few seconds with done/total, rate and ETA, so a batch job's log shows it is alive.
"""Progress reporting shared by the apps (generate, train, compare, simulate).

    with Progress(total=120, label="cache 3f2a") as bar:
        for item in work:
            ...
            bar.advance()

On a terminal this is a rich progress bar; otherwise (a log file, CI, a batch scheduler) it prints
`label: 40/120 (33%) 2.1/s, elapsed 0:00:19, ETA 0:00:38` to stderr at most every `interval` seconds
and once at the end.
"""
from __future__ import annotations

import sys
import time
from typing import TextIO

from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
from rich.progress import Progress as RichProgress

LOG_INTERVAL_S = 5.0


def clock(seconds: float) -> str:
    """Seconds as H:MM:SS."""
    s = int(round(max(0.0, seconds)))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def progress_line(label: str, done: int, total: int, elapsed: float) -> str:
    """The log line: done/total, percent, rate and the linear ETA (`?` before the first item)."""
    pct = 100.0 * done / total if total else 100.0
    rate = done / elapsed if elapsed > 0 else 0.0
    eta = clock((total - done) / rate) if rate > 0 else "?"
    return (f"{label}: {done}/{total} ({pct:.0f}%) {rate:.3g}/s, elapsed {clock(elapsed)}, "
            f"ETA {eta}")


class Progress:
    """Count `total` items. enabled=False: silent. tty=None: decide from `stream.isatty()`."""

    def __init__(self, total: int, label: str, enabled: bool = True, stream: TextIO | None = None,
                 interval: float = LOG_INTERVAL_S, tty: bool | None = None):
        self.total, self.label, self.enabled = int(total), label, bool(enabled)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else bool(tty)
        self.interval, self.done = float(interval), 0
        self._rich: RichProgress | None = None
        self._start = self._last = 0.0

    def __enter__(self) -> Progress:
        self._start = self._last = time.monotonic()
        if self.enabled and self.tty:
            self._rich = RichProgress(TextColumn(self.label), BarColumn(), MofNCompleteColumn(),
                                      TimeRemainingColumn())
            self._rich.__enter__()
            self._task = self._rich.add_task(self.label, total=self.total)
        return self

    def advance(self, n: int = 1) -> None:
        self.done += int(n)
        if not self.enabled:
            return
        if self._rich is not None:
            self._rich.advance(self._task, n)
            return
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._last = now
            self._print(now)

    def _print(self, now: float) -> None:
        print(progress_line(self.label, self.done, self.total, now - self._start), file=self.stream,
              flush=True)

    def __exit__(self, *exc) -> None:
        if self._rich is not None:
            self._rich.__exit__(*exc)
        elif self.enabled and exc[0] is None:
            self._print(time.monotonic())
