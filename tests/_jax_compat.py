"""The few JAX calls whose names moved between the lowest JAX ``pyproject.toml`` allows (0.7)
and the current one, for the tests (``QCM_CI_LOWEST_JAX=1 .ci/run`` runs them on both)."""

import jax


def enable_x64(on: bool = True):
    """``with enable_x64(True): ...``: ``jax.enable_x64`` where JAX has it, else 0.7's
    ``jax.experimental.enable_x64``."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(on)
    from jax.experimental import enable_x64 as experimental

    return experimental(on)


def unregister_duration_listener(listener) -> None:
    """Remove a ``jax.monitoring`` duration listener (public from JAX 0.8, private before)."""
    if hasattr(jax.monitoring, "unregister_event_duration_listener"):
        jax.monitoring.unregister_event_duration_listener(listener)
        return
    from jax._src import monitoring

    monitoring._unregister_event_duration_listener_by_callback(listener)
