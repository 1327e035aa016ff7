"""Figures drawn beside the computation: one worker thread draws and saves them, in order.

Drawing a figure is Python and matplotlib, on one core (0.2–0.5 s each at 150 dpi), while the
simulations and NSGA-II run in compiled programs that release the interpreter. A command that
hands its figures to a :class:`FigureWriter` goes on computing while they are drawn
(``qcm-jax reproduce`` draws its first five figures during the optimization).

matplotlib is not thread-safe, so a job is a function that makes and saves a figure (never a
figure made elsewhere), the jobs run one at a time on the writer's thread, and nothing else in
the process should draw while a writer is open. Each figure is written atomically
(:func:`qcm_jax.files.save_figure`), so a file is whole or absent whatever stops the run.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

__all__ = ["FigureWriter"]


class FigureWriter:
    """Runs figure jobs on a thread of their own; :meth:`close` waits for them.

    Args:
        background: False runs each job at once in the caller's thread (the same files, for
            callers that want no thread).

    Use as a context manager: leaving the block waits for every job and raises the first
    error a job raised (the jobs after it are skipped); leaving it by an exception drops the
    jobs not yet started, lets the running one finish and lets the exception through.
    """

    def __init__(self, *, background: bool = True):
        self._pool = ThreadPoolExecutor(1, "qcm_jax-figures") if background else None
        self._futures: list[Future] = []
        self._failed = threading.Event()

    def submit(self, job: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Run ``job(*args, **kwargs)`` after the jobs submitted before it.

        The arguments are read when the job runs: pass arrays the caller no longer changes.
        """
        if self._pool is None:
            job(*args, **kwargs)
            return

        def run():
            if self._failed.is_set():  # an earlier job failed: close() reports that one
                return
            try:
                job(*args, **kwargs)
            except BaseException:
                self._failed.set()
                raise

        self._futures.append(self._pool.submit(run))

    def close(self) -> None:
        """Wait for every job; raise the first error one raised."""
        if self._pool is None:
            return
        try:
            for future in self._futures:
                future.result()
        finally:
            self._pool.shutdown(wait=True)
            self._futures.clear()

    def __enter__(self) -> FigureWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
