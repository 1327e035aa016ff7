"""A dependency-free progress bar on stderr for long runs.

Shown only when it helps: stderr is a terminal (or ``force=True``), and only once a run has
taken longer than ``delay`` seconds, so quick commands and pipelines stay silent.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """``with Progress(total, "sweep") as bar: ... bar.update(n)``."""

    def __init__(self, total: int, desc: str = "", *, enabled: bool | None = None,
                 delay: float = 2.0, stream=None):
        self.total = max(int(total), 1)
        self.desc = desc
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = enabled
        self.delay = delay
        self.done = 0
        self.start = time.perf_counter()
        self._shown = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self._shown:
            self._draw(final=True)
            self.stream.write("\n")
            self.stream.flush()

    def update(self, n: int = 1) -> None:
        self.done = min(self.done + int(n), self.total)
        if self.enabled and (self._shown or time.perf_counter() - self.start >= self.delay):
            self._shown = True
            self._draw()

    def _draw(self, final: bool = False) -> None:
        elapsed = time.perf_counter() - self.start
        frac = self.done / self.total
        width = 30
        bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
        eta = elapsed / frac - elapsed if frac > 0 and not final else 0.0
        self.stream.write(
            f"\r{self.desc} [{bar}] {self.done}/{self.total} {elapsed:6.1f}s"
            + (f" eta {eta:5.1f}s" if eta else "")
        )
        self.stream.flush()
