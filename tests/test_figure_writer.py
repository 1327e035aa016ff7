"""The figure writer: jobs in order on one thread of their own, errors where the caller waits."""

import threading

import pytest

from qcm_jax.figure_writer import FigureWriter


def test_jobs_run_in_order_on_one_other_thread():
    seen = []
    release = threading.Event()

    def job(i):
        if i == 0:
            release.wait(5)  # the caller goes on while the first job is still running
        seen.append((i, threading.current_thread().name))

    with FigureWriter() as writer:
        for i in range(4):
            writer.submit(job, i)
        assert seen == []
        release.set()
    assert [i for i, _ in seen] == [0, 1, 2, 3]
    names = {name for _, name in seen}
    assert len(names) == 1 and threading.current_thread().name not in names


def test_first_error_is_raised_and_later_jobs_are_skipped():
    seen = []

    def fail():
        raise RuntimeError("drawing failed")

    with pytest.raises(RuntimeError, match="drawing failed"):
        with FigureWriter() as writer:
            writer.submit(seen.append, 1)
            writer.submit(fail)
            writer.submit(seen.append, 3)
    assert seen == [1]


def test_an_error_in_the_caller_drops_the_jobs_not_started():
    seen = []
    started, release = threading.Event(), threading.Event()

    def slow():
        started.set()
        release.wait(5)
        seen.append("slow")

    with pytest.raises(KeyError):
        with FigureWriter() as writer:
            writer.submit(slow)
            writer.submit(seen.append, "dropped")
            started.wait(5)
            threading.Timer(0.2, release.set).start()  # after the writer has been left
            raise KeyError("the study failed")
    assert seen == ["slow"]  # the running job finished (its file whole), the next never ran


def test_without_background_jobs_run_at_once():
    seen = []
    writer = FigureWriter(background=False)
    writer.submit(lambda: seen.append(threading.current_thread().name))
    assert seen == [threading.current_thread().name]
    writer.close()
