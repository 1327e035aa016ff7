"""Counting XLA compilations in a block of test code (JAX's monitoring events)."""

import contextlib

import jax

from _jax_compat import unregister_duration_listener

_EVENT = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def counting_compilations():
    """``with counting_compilations() as compiles: ...``: ``compiles`` is the list of the
    backend compilations' durations (s) that ran inside the block (cache hits do not count)."""
    compiles = []

    def listener(event, duration, **_):
        if event == _EVENT:
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield compiles
    finally:
        unregister_duration_listener(listener)
